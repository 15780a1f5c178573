"""The FMI 2.0 co-simulation side of a biped-cosim FMU: state machine, checks and statuses.

The FMU's binary (fmus/native/fmi2_python.c) is a thin C layer: each fmi2* call becomes one call
of a method of `FmiInstance` below, which returns `(status, value, logs)`; the C layer passes the
logs to the host's logger and returns the status. So every decision is made here, in Python:

* every call is checked against the FMI 2.0 co-simulation state machine (instantiated ->
  initialization mode -> stepping -> terminated, plus error); a call in the wrong state returns
  fmi2Error with a log message and changes nothing;
* a value the FMU refuses (wrong type, NaN, out of range, a value the component's parameters
  refuse, a fixed parameter after initialisation, an output, an unknown value reference) makes
  that setter return fmi2Error and log why; nothing of that call is applied;
* fmi2Instantiate checks the GUID, the FMU type, the Python version its binary is built for and
  the declared Python requirements
  (resources/requirements.txt) and returns NULL with a log message naming what is wrong;
* a failure inside the component (initialisation, a step, a state restore) returns fmi2Error,
  logs the exception and puts the instance in the error state, from which fmi2Reset,
  fmi2SetFMUstate (of a state saved before) and fmi2FreeInstance lead out;
* a component that ends its run (a `terminal` output became true or non-zero, e.g. the plant
  fell) makes that fmi2DoStep return fmi2Discard, fmi2GetBooleanStatus(fmi2Terminated) true,
  and logs the reason; its outputs keep their last values and can still be read;
* non-finite or non-positive step sizes, steps ending beyond the clock's range (2**53 ns, about
  104 days), start times that are not finite, negative or beyond that range, stop times that
  are not finite or beyond it, and a stop time before the start time are refused with
  fmi2Error (fmi2SetupExperiment), the message naming the value.

Nothing here raises into the C layer: an unexpected exception is caught, logged and returned as
fmi2Error. Statuses are FMI 2.0's: 0 OK, 1 Warning, 2 Discard, 3 Error, 4 Fatal.
"""

from __future__ import annotations

import json
import math
import os
import sys
import traceback
from pathlib import Path
from typing import Any

OK, WARNING, DISCARD, ERROR, FATAL = 0, 1, 2, 3, 4
_STATUS_NAMES = {OK: "logStatusOk", WARNING: "logStatusWarning", DISCARD: "logStatusDiscard",
                 ERROR: "logStatusError", FATAL: "logStatusFatal"}
CO_SIMULATION = 1
TERMINATED, LAST_SUCCESSFUL_TIME, DO_STEP_STATUS, PENDING_STATUS = 3, 2, 0, 1
REQUIREMENTS_FILE = "requirements.txt"
#: set to "1" by a host that cannot survive fmi2Error in fmi2ExitInitializationMode (libcosim 0.x
#: runs it in a worker thread without a handler and aborts the process) and cannot go on after
#: an fmi2Discard (libcosim 0.x counts it as a failed step): instances created meanwhile report a
#: failed initialisation as fmi2Warning and fail their first fmi2DoStep, and a step that ends the
#: run as fmi2Warning (the terminal output is readable), the next one as fmi2Discard
DEFER_ENVIRONMENT = "BIPED_COSIM_FMU_DEFER"
#: the phase names hosts in this process see in last_errors()
PHASES = {"fmi2ExitInitializationMode": "initialize", "fmi2DoStep": "do_step",
          "fmi2GetFMUstate": "get_fmu_state", "fmi2SetFMUstate": "set_fmu_state",
          "fmi2Terminate": "terminate", "fmi2FreeInstance": "terminate", "fmi2Reset": "reset"}
#: times are whole nanoseconds below 2**53 (exact in a double): about 104 days
CLOCK_RANGE_S = 2**53 / 1e9


class FmiCallError(Exception):
    """A call the FMU refuses: returned as fmi2Error with this message logged."""


# -- fmi2Instantiate --------------------------------------------------------------------------
def instantiate(name: str, fmu_type: int, guid: str, resource_uri: str, resources: str,
                visible: int, logging_on: int):
    """(status, FmiInstance or None, logs): the checks of fmi2Instantiate, then the instance."""
    logs: list[tuple[int, str, str]] = []

    def refuse(message: str):
        logs.append((ERROR, "logStatusError", f"fmi2Instantiate of {name!r}: {message}"))
        return ERROR, None, logs
    try:
        # the requirements first: the FMU's own modules import them (slave.py: pythonfmu, numpy)
        missing = check_requirements(Path(resources or ".") / REQUIREMENTS_FILE)
        if missing:
            return refuse("the Python environment running this FMU lacks what it declares in "
                          f"resources/{REQUIREMENTS_FILE}: " + "; ".join(missing)
                          + ". Install them in that environment (pip install -r "
                          f"resources/{REQUIREMENTS_FILE}), see docs/fmus.md")
        from biped_cosim.fmus.slave import read_spec
        spec = read_spec(resources)
        if fmu_type != CO_SIMULATION:
            return refuse("this FMU is a co-simulation FMU only (fmuType must be fmi2CoSimulation)")
        if guid != spec.get("guid"):
            return refuse(f"wrong GUID {guid!r}: this FMU's modelDescription.xml has "
                          f"{spec.get('guid')!r} (is the host reading another FMU's description?)")
        if not name:
            return refuse("the instance name is empty")
        here = f"{sys.version_info.major}.{sys.version_info.minor}"
        if spec.get("python") not in (None, here):
            return refuse(f"its binary is built for CPython {spec['python']}, this host runs "
                          f"Python {here} ({sys.executable})")
        instance = FmiInstance(name, resources, bool(logging_on))
    except ModuleNotFoundError as error:  # installed by name, yet not importable here
        return refuse(f'the FMU\'s Python code cannot import the module "{error.name}" in '
                      f"{sys.executable} ({error}): install the FMU's requirements in that "
                      f"environment (pip install -r resources/{REQUIREMENTS_FILE}: "
                      f"{_requirement_names(Path(resources or '.') / REQUIREMENTS_FILE)}), see "
                      "docs/fmus.md")
    except BaseException as error:  # noqa: BLE001 - returned as a status, never raised
        return refuse(f"{type(error).__name__}: {error}")
    return OK, instance, logs + instance.take_logs()


def check_requirements(path: Path) -> list[str]:
    """Why each requirement of `path` ("name>=1.2" or "name==1.2", one a line) is not met."""
    import importlib.metadata
    problems = []
    if not path.is_file():
        return [f"{path.name} is missing"]
    for line in path.read_text(encoding="utf-8").splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        name, operator, wanted = _split_requirement(line)
        try:
            have = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            problems.append(f"{name} is not installed (needs {operator}{wanted})" if operator
                            else f"{name} is not installed")
            continue
        if operator and not _version_ok(have, operator, wanted):
            problems.append(f"{name} {have} is installed, the FMU needs {name}{operator}{wanted}")
    return problems


def _requirement_names(path: Path) -> str:
    """The requirement lines of `path`, comma-separated ("" when it cannot be read)."""
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except OSError:
        return ""
    return ", ".join(line.strip() for line in lines
                     if line.strip() and not line.lstrip().startswith("#"))


def _split_requirement(line: str) -> tuple[str, str, str]:
    for operator in (">=", "==", "<="):
        if operator in line:
            name, _, version = line.partition(operator)
            return name.strip(), operator, version.strip()
    return line.strip(), "", ""


def _version_key(text: str) -> tuple:
    parts = []
    for piece in text.replace("-", ".").split("."):
        digits = "".join(ch for ch in piece if ch.isdigit())
        if not digits:
            break
        parts.append(int(digits))
        if not piece.isdigit():
            break
    return tuple(parts)


def _version_ok(have: str, operator: str, wanted: str) -> bool:
    a, b = _version_key(have), _version_key(wanted)
    n = max(len(a), len(b))
    a, b = a + (0,) * (n - len(a)), b + (0,) * (n - len(b))
    return {">=": a >= b, "==": a == b, "<=": a <= b}[operator]


# -- the instance -------------------------------------------------------------------------------
class FmiInstance:
    """One FMU instance: FMI 2.0's state machine around a `ComponentSlave` (see the module doc)."""

    def __init__(self, name: str, resources: str, logging_on: bool):
        self.name = name
        self.resources = resources
        self.logging_on = logging_on
        self.defer_initialization_errors = os.environ.get(DEFER_ENVIRONMENT) == "1"
        self.deferred_error: str | None = None
        self.logs: list[tuple[int, str, str]] = []
        self._new_slave()

    def _new_slave(self) -> None:
        from biped_cosim.fmus.slave import ComponentSlave
        self.slave = ComponentSlave(instance_name=self.name, resources=self.resources)
        self.state = "instantiated"   # initialization, stepping, terminated, error
        self.terminated = False        # fmi2GetBooleanStatus(fmi2Terminated)
        self.last_successful_time = self.slave.start_time
        self.error_reason = ""
        self.ending: str | None = None  # a deferred end of the run (DEFER_ENVIRONMENT)

    # -- plumbing ---------------------------------------------------------------------------
    def log(self, status: int, message: str) -> None:
        if status == OK and not self.logging_on:
            return
        self.logs.append((status, _STATUS_NAMES.get(status, "logAll"), message))

    def take_logs(self) -> list[tuple[int, str, str]]:
        for message in getattr(self.slave, "log_queue", []):
            status = int(message.status)
            if status != OK or self.logging_on:
                category = message.category or _STATUS_NAMES.get(status, "logAll")
                self.logs.append((status, str(category), str(message.msg)))
        if hasattr(self.slave, "log_queue"):
            self.slave.log_queue.clear()
        logs, self.logs = self.logs, []
        return logs

    def _run(self, function: str, body, *args, states: tuple[str, ...] | None = None,
             fails_instance: bool = False):
        """(status, value, logs) of `body(*args)`, which returns a value or (status, value)."""
        try:
            if states is not None and self.state not in states:
                why = (f" ({self.error_reason})" if self.state == "error" and self.error_reason
                       else "")
                raise FmiCallError(f"not allowed in state {self.state}{why}; allowed in: "
                                   f"{', '.join(states)}")
            result = body(*args)
            status, value = result if isinstance(result, _Status) else (OK, result)
        except FmiCallError as error:
            status, value = ERROR, None
            self.log(ERROR, f"{function}: {error}")
        except BaseException as error:  # noqa: BLE001 - a status, never an exception
            status, value = ERROR, None
            self.slave.report(PHASES.get(function, function), error, loud=fails_instance)
            self.log(ERROR, f"{function} failed: {type(error).__name__}: {error}")
            if fails_instance:
                self.state = "error"
                self.error_reason = f"{function} failed: {type(error).__name__}: {error}"
        return status, value, self.take_logs()

    def refuse(self, message: str):
        return self._run("call", _raise, message)

    # -- life cycle ----------------------------------------------------------------------------
    def set_debug_logging(self, logging_on: int, categories: list[str]):
        def body():
            self.logging_on = bool(logging_on)
        return self._run("fmi2SetDebugLogging", body)

    def setup_experiment(self, tolerance_defined: int, tolerance: float, start_time: float,
                         stop_time_defined: int, stop_time: float):
        """Keep the start time (s); refuse times the FMU's clock cannot count (see
        check_experiment_times). The tolerance is not used (the FMU steps with its own)."""
        def body():
            check_experiment_times(start_time, stop_time if stop_time_defined else None)
            self.slave.setup_experiment(start_time)
            self.last_successful_time = self.slave.start_time
        return self._run("fmi2SetupExperiment", body, states=("instantiated",))

    def enter_initialization_mode(self):
        def body():
            self.slave.enter_initialization_mode()
            self.state = "initialization"
        return self._run("fmi2EnterInitializationMode", body, states=("instantiated",))

    def exit_initialization_mode(self):
        def body():
            self.state = "error"  # unless initialisation succeeds
            self.error_reason = "the initialisation failed"
            self.slave.exit_initialization_mode()
            self.state = "stepping"
            self.error_reason = ""
        status, value, logs = self._run("fmi2ExitInitializationMode", body,
                                        states=("initialization",), fails_instance=True)
        if status == ERROR and self.defer_initialization_errors and self.state == "error":
            self.deferred_error = self.error_reason
            self.state = "stepping"
            logs = [(WARNING, "logStatusWarning", text + " (reported as fmi2Error by the first "
                     "fmi2DoStep: the host asked to defer it)") for _, _, text in logs]
            return WARNING, value, logs
        return status, value, logs

    def do_step(self, current_time: float, step_size: float, no_set_prior: int):
        def body():
            if not math.isfinite(current_time):
                raise FmiCallError("currentCommunicationPoint must be finite, got "
                                   f"{current_time!r}")
            if not (math.isfinite(step_size) and step_size > 0.0):
                raise FmiCallError("communicationStepSize must be finite and > 0, got "
                                   f"{step_size!r}")
            if abs(current_time) + step_size >= CLOCK_RANGE_S:
                raise FmiCallError(f"the step from {current_time!r} s by {step_size!r} s ends "
                                   f"beyond the FMU's clock (whole nanoseconds below 2**53 ns, "
                                   f"{CLOCK_RANGE_S:.0f} s)")
            if self.ending and not self.terminated:
                self.terminated = True
                self.last_successful_time = float(current_time)
                self.log(DISCARD, f"fmi2DoStep at t = {current_time:.9g} s: {self.ending}; "
                                  "fmi2Terminated is true")
                return _Status(DISCARD, None)
            if self.terminated:
                self.log(DISCARD, f"fmi2DoStep at t = {current_time:.9g} s: the run has ended "
                                  f"({self.slave.termination_reason()}); call fmi2Terminate")
                return _Status(DISCARD, None)
            if self.deferred_error:
                self.state, self.error_reason = "error", self.deferred_error
                raise FmiCallError(f"{self.deferred_error} (deferred from "
                                   "fmi2ExitInitializationMode)")
            self.state = "error"  # unless the step completes
            self.error_reason = f"fmi2DoStep at t = {current_time:.9g} s failed"
            self.slave.do_step(current_time, step_size)
            self.state = "stepping"
            self.error_reason = ""
            reason = self.slave.termination_reason()
            if reason and self.defer_initialization_errors and not self.ending:
                self.ending = reason
                self.log(WARNING, f"fmi2DoStep from t = {current_time:.9g} s: {reason}; the next "
                                  "fmi2DoStep returns fmi2Discard (the host asked to defer it)")
                self.last_successful_time = float(current_time) + float(step_size)
                return _Status(WARNING, None)
            if reason:
                self.terminated = True
                self.last_successful_time = float(current_time)
                self.log(DISCARD, f"fmi2DoStep from t = {current_time:.9g} s: {reason}; "
                                  "fmi2Terminated is true")
                return _Status(DISCARD, None)
            self.last_successful_time = float(current_time) + float(step_size)
            return None
        return self._run("fmi2DoStep", body, states=("stepping",), fails_instance=True)

    def cancel_step(self):
        return self._run("fmi2CancelStep", _raise,
                         "no asynchronous step to cancel (fmi2DoStep always completes before "
                         "it returns)")

    def terminate(self):
        def body():
            self.slave.terminate()
            self.state = "terminated"
        return self._run("fmi2Terminate", body, states=("stepping", "error"))

    def reset(self):
        def body():
            try:
                self.slave.terminate()
            except Exception:  # noqa: BLE001 - the instance is being replaced
                pass
            self._new_slave()
        return self._run("fmi2Reset", body)

    def free_instance(self):
        def body():
            if self.state in ("stepping", "initialization"):
                self.slave.terminate()
        return self._run("fmi2FreeInstance", body)

    # -- values ----------------------------------------------------------------------------------
    def get(self, kind: str, vrs: list[int]):
        def body():
            if self.state in ("initialization", "stepping", "terminated", "error", "instantiated"):
                return self.slave.get_values(kind, vrs)
        return self._run(f"fmi2Get{kind}", body)

    def set(self, kind: str, vrs: list[int], values: list[Any]):
        return self._run(f"fmi2Set{kind}", self.slave.set_values, kind, vrs, values, self.state,
                         states=("instantiated", "initialization", "stepping"))

    # -- status ------------------------------------------------------------------------------------
    def get_status(self, kind: str, which: int):
        def body():
            if kind == "Boolean" and which == TERMINATED:
                return bool(self.terminated)
            if kind == "Real" and which == LAST_SUCCESSFUL_TIME:
                return float(self.last_successful_time)
            if kind == "Status" and which == DO_STEP_STATUS:
                raise FmiCallError("fmi2DoStepStatus: there is no asynchronous step "
                                   "(fmi2DoStep never returns fmi2Pending)")
            raise FmiCallError(f"status kind {which} is not available through fmi2Get{kind}Status "
                               "(fmi2Terminated: Boolean; fmi2LastSuccessfulTime: Real)")
        return self._run(f"fmi2Get{kind}Status", body,
                         states=("stepping", "terminated", "error"))

    # -- FMU state ------------------------------------------------------------------------------
    def get_fmu_state(self):
        def body():
            payload = {"fmi_state": self.state, "terminated": self.terminated,
                       "ending": self.ending,
                       "last_successful_time": self.last_successful_time}
            return self.slave.get_fmu_state(payload)
        return self._run("fmi2GetFMUstate", body,
                         states=("instantiated", "initialization", "stepping", "terminated"))

    def check_fmu_state(self, data: bytes):
        return self._run("fmi2DeSerializeFMUstate", self.slave.check_fmu_state, data)

    def set_fmu_state(self, data: bytes):
        def body():
            payload = self.slave.set_fmu_state(data)
            self.state = payload["fmi_state"]
            self.terminated = payload["terminated"]
            self.ending = payload.get("ending")
            self.last_successful_time = payload["last_successful_time"]
            self.error_reason = ""
        return self._run("fmi2SetFMUstate", body,
                         states=("instantiated", "initialization", "stepping", "terminated",
                                 "error"))

    def summary_json(self) -> str:  # convenience for hosts in this process
        return json.dumps(self.slave.summary())


def check_experiment_times(start_time: float, stop_time: float | None) -> None:
    """FmiCallError naming the bad value unless start_time (s) is finite, not negative and
    inside the clock's range (t < 2**53 ns), and stop_time (s; None: not defined) is finite,
    inside that range and not before start_time."""
    if not (math.isfinite(start_time) and 0.0 <= start_time < CLOCK_RANGE_S):
        raise FmiCallError(f"startTime = {start_time!r} s is not a time the FMU can start at: it "
                           f"must be finite, >= 0 s and below {CLOCK_RANGE_S:.0f} s (whole "
                           "nanoseconds below 2**53 ns)")
    if stop_time is None:
        return
    if not (math.isfinite(stop_time) and abs(stop_time) < CLOCK_RANGE_S):
        raise FmiCallError(f"stopTime = {stop_time!r} s must be finite and below "
                           f"{CLOCK_RANGE_S:.0f} s")
    if stop_time < start_time:
        raise FmiCallError(f"stopTime = {stop_time!r} s is before startTime = {start_time!r} s")


class _Status(tuple):
    """(status, value) returned by a body that wants another status than fmi2OK."""

    def __new__(cls, status: int, value: Any):
        return super().__new__(cls, (status, value))


def _raise(message: str):
    raise FmiCallError(message)


def format_exception(error: BaseException) -> str:
    return "".join(traceback.format_exception(error))
