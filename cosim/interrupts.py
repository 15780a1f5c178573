"""How a run turns SIGINT (Ctrl-C), SIGTERM (`kill`) and SIGHUP (a closed terminal) into an
orderly end: status "interrupted", every completed row kept, summary.json written.

`InterruptGuard` is installed for a whole run (main thread only, where Python runs handlers):

- the first signal is *remembered* (`signal_name`) and, unless the guard is holding, raised as
  `SignalInterrupt` at once, so a long computation (a 35 s first compile) stops promptly;
- inside `with guard.holding():` (a row being written, the summary being written) a signal is
  only remembered and raised when the block ends, so a row is never torn or lost;
- later signals are only remembered: the clean-up they would interrupt is what saves the run;
- after `settle()` (the run's final record is written) every signal is only remembered: a signal
  in the last moments of a process cannot change how it ended, nor kill it by the signal;
- a signal the process inherited as ignored (`nohup` ignores SIGHUP, a shell script's `&` job
  ignores SIGINT) stays ignored: the guard never installs a handler for it.

The command line installs one guard for its whole `main` (biped_cosim.app.cli) and gives it to
`run_system`, so that a signal at any moment of the command is seen by the run (`interrupts=`).

A component's library may swallow the raised interrupt (CasADi turns it into a failed solve, a
`SystemError` or a `RuntimeError`). The run loop therefore asks the guard, not the exception:
once a signal arrived, whatever ended the run (or nothing: `raise_if_signalled` after each step)
ends it as "interrupted".
"""

from __future__ import annotations

import contextlib
import signal
import threading

SIGNALS = tuple(s for s in (signal.SIGINT, signal.SIGTERM, getattr(signal, "SIGHUP", None)) if s)


class SignalInterrupt(KeyboardInterrupt):
    """A termination signal turned into an interrupt; `signal_name` is "SIGINT", "SIGTERM"..."""

    def __init__(self, signal_name: str):
        super().__init__(signal_name)
        self.signal_name = signal_name


def signal_label(name: str | None) -> str:
    """How a stop reason names a signal: "Ctrl-C" for SIGINT, else its name."""
    return "Ctrl-C" if name in (None, "SIGINT") else name


class InterruptGuard:
    """Remembers the first termination signal of a run; raises it unless holding (see module)."""

    def __init__(self):
        self.signal_name: str | None = None
        self.raised = False      # the handler raised once (it never raises twice)
        self.delivered = False   # the run loop got the interrupt (not swallowed on the way)
        self._hold = 0
        self._previous: dict = {}

    @property
    def signalled(self) -> bool:
        return self.signal_name is not None

    def install(self) -> "InterruptGuard":
        """Handle SIGINT, SIGTERM and SIGHUP (main thread only), but those that are ignored
        (SIG_IGN, as a process inherits it from `nohup` or a script's background job)."""
        if threading.current_thread() is threading.main_thread():
            for number in SIGNALS:
                previous = signal.getsignal(number)
                if previous == signal.SIG_IGN:
                    continue
                self._previous[number] = previous
                signal.signal(number, self._on_signal)
        return self

    def settle(self) -> None:
        """From now on a signal is only remembered, never raised (a run's record is final)."""
        self._hold += 1

    def ignore_until_exit(self) -> None:
        """For a process about to exit: its signals ignored (SIG_IGN) from now on. Python's
        finalisation puts back the default action of every signal with a Python handler, which
        would let a signal in the last moments kill the process by it; an ignore it keeps."""
        for number in self._previous:
            signal.signal(number, signal.SIG_IGN)
        self._previous = {}

    def uninstall(self) -> None:
        for number, handler in self._previous.items():
            signal.signal(number, handler if handler is not None else signal.SIG_DFL)
        self._previous = {}

    def _on_signal(self, number, frame) -> None:
        if self.signal_name is None:
            self.signal_name = signal.Signals(number).name
        if not self._hold and not self.raised:
            self.raised = True
            raise SignalInterrupt(self.signal_name)

    def note(self, interrupt: BaseException | None = None) -> None:
        """The run loop got the interrupt (a KeyboardInterrupt, or an exception a library made of
        it); one raised by code rather than a signal counts as Ctrl-C."""
        if self.signal_name is None:
            self.signal_name = getattr(interrupt, "signal_name", None) or "SIGINT"
        self.raised = self.delivered = True

    def raise_if_signalled(self) -> None:
        """Raise the remembered signal now if it arrived but was held, or swallowed on its way."""
        if self.signal_name is not None and not self.delivered:
            self.raised = True
            raise SignalInterrupt(self.signal_name)

    @contextlib.contextmanager
    def holding(self, deliver: bool = True):
        """Signals inside the block are remembered; with `deliver`, raised when it ends."""
        self._hold += 1
        try:
            yield self
        finally:
            self._hold -= 1
        if deliver and not self._hold:
            self.raise_if_signalled()
