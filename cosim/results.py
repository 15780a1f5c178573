"""What a run leaves on disk: results.csv (streamed), run.json (the resolved system), summary.json.

results.csv has the header ``time,instance.port,...`` and one row per communication point, the
start time included, each row flushed as soon as it is written, so a run that stops for any reason
keeps every step it computed. Reals are written with full precision (``repr``), Integers as
integers, Booleans as 1/0, Strings as text (quoted by the csv module when needed).

summary.json is written at the end, whatever the end was (see `build_summary`), and again when
the plots are drawn. What those final writes need is reserved on the disk before the run starts
(`RecordReserve`: a full disk mid-run cannot leave the run without its end): a final write that
finds the disk full releases the reserve and tries again (`write_record`); a summary too large
even then is written without its lists and the components' own sections (`compact_summary`).
"""

from __future__ import annotations

import csv
import errno
import importlib
import io
import json
import math
import os
import warnings
from pathlib import Path
from typing import Any, Iterable, Mapping

from biped_cosim.cosim.checking import Column

RESULTS_FILE = "results.csv"
SUMMARY_FILE = "summary.json"
RUN_FILE = "run.json"

#: Keys the master writes itself; a component summary never overrides them.
MASTER_KEYS = ("status", "stop_reason", "sim_time_s", "wall_time_s", "steps_taken", "start_time_s",
               "stop_time_s", "macro_step_s", "algorithm", "engine", "config_file", "error",
               "components", "warnings", "summary_conflicts", "summary_errors", "terminate_errors",
               "interrupted_in", "requested_stop_time_s", "stop_time_note", "plots", "libcosim",
               "record_note")


class ResultsWriteError(OSError):
    """results.csv or a JSON file of the run could not be written; the message names the file."""


class ResultsError(ValueError):
    """results.csv cannot be read (the message names the file and the line)."""


class CsvRecorder:
    """Streams the recorded columns to results.csv, one flushed row per communication point.

    Each row is written with one `os.write` of its bytes; if that fails (a full disk, a file size
    limit) the file is cut back to the last complete row and `ResultsWriteError` names the file,
    so results.csv never ends in a torn row.
    """

    def __init__(self, path: Path, columns: Iterable[Column]):
        self.path = Path(path)
        self.columns = tuple(columns)
        self.rows = 0
        self.last_tick: int | None = None  # master tick of the last row written
        self._fd: int | None = None
        self._size = 0  # bytes of complete rows
        self._getters = [(c.instance, c.port.name, c.port.causality == "input", c.port.type)
                         for c in self.columns]

    def open(self) -> None:
        try:
            self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        except OSError as error:
            raise ResultsWriteError(error.errno,
                                    f"cannot write {self.path}: {error.strerror}") from None
        self._write(["time"] + [c.name for c in self.columns])

    def _write(self, row: list) -> None:
        text = io.StringIO()
        csv.writer(text).writerow(row)
        data = text.getvalue().encode("utf-8")
        try:
            view = memoryview(data)
            while view:
                view = view[os.write(self._fd, view):]
        except OSError as error:
            try:
                os.ftruncate(self._fd, self._size)
                os.lseek(self._fd, self._size, os.SEEK_SET)
            except OSError:
                pass
            raise ResultsWriteError(error.errno, f"cannot write {self.path} (row {self.rows + 1} "
                                    f"cut off, the {self.rows} rows before it kept): "
                                    f"{error.strerror}") from None
        self._size += len(data)

    def record(self, master) -> None:
        """Append the row of the master's present communication point."""
        row = [repr(master.tick / 1_000_000_000)]
        outputs = master.outputs
        components = master.components
        for instance, port, is_input, port_type in self._getters:
            value = components[instance].inputs[port] if is_input else outputs[instance][port]
            if port_type == "Real":
                row.append(repr(float(value)))
            elif port_type == "Boolean":
                row.append("1" if value else "0")
            else:
                row.append(value)
        self._write(row)
        self.rows += 1
        self.last_tick = master.tick

    def close(self) -> None:
        if self._fd is not None:
            fd, self._fd = self._fd, None
            try:
                os.fsync(fd)
            except OSError:
                pass
            finally:
                os.close(fd)


def read_results(path: Path, notes: list | None = None) -> dict[str, list]:
    """results.csv as {column: values}; numeric columns as floats, the others as strings.

    The one reader of results.csv. A last row without its line end (a run killed or a disk full
    while writing it) is skipped and said so: appended to `notes` if given, else a
    `ResultsWarning`. Any other malformed row is a `ResultsError` naming the file and line.
    """
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8")
    except FileNotFoundError:
        raise ResultsError(f"{path}: no such file (run `biped-cosim run CONFIG --out DIR` "
                           "first)") from None
    except (OSError, UnicodeDecodeError) as error:
        raise ResultsError(f"{path}: cannot read it: {error}") from None
    lines = text.splitlines(keepends=True)
    if lines and not lines[-1].endswith(("\n", "\r")):
        _note(notes, f"{path}: the last row (line {len(lines)}) is cut short (the run was "
                     "killed or its disk was full); it is skipped")
        lines = lines[:-1]
    rows = list(csv.reader(lines))
    if not rows:
        return {}
    header = rows[0]
    columns: list[list] = [[] for _ in header]
    for number, row in enumerate(rows[1:], start=2):
        if len(row) != len(header):
            raise ResultsError(f"{path}: line {number} has {len(row)} fields, the header "
                               f"{len(header)} (two runs wrote into one directory?)")
        for values, item in zip(columns, row, strict=False):
            values.append(item)
    table = {}
    for name, values in zip(header, columns, strict=False):
        try:
            table[name] = [float(v) for v in values]
        except ValueError:
            table[name] = values
    return table


class ResultsWarning(UserWarning):
    """Something a reader of results.csv skipped (a torn last row)."""


def _note(notes: list | None, message: str) -> None:
    if notes is None:
        warnings.warn(message, ResultsWarning, stacklevel=3)
    else:
        notes.append(message)


def find_instances(description: Mapping[str, Any], component_class: type) -> list[str]:
    """The instances of a run (its run.json content) that are a `component_class` (or a subclass),
    in the run's order: tools find the instances they draw by what they are, not by name. What an
    instance is: its `class` (a Python instance), or its `fmu_component`, the component its FMU
    says it runs (an FMU built by biped-cosim, e.g. from an .ssp); older run.json files name the
    class as the `component`."""
    wanted = f"{component_class.__module__}:{component_class.__qualname__}"
    names = []
    for name, instance in (description.get("instances") or {}).items():
        if not isinstance(instance, Mapping):
            continue
        spec = instance.get("class") or instance.get("fmu_component")
        if not isinstance(spec, str):
            spec = instance.get("component")
        if not isinstance(spec, str) or ":" not in spec:
            continue
        if spec == wanted or _is_subclass(spec, component_class):
            names.append(name)
    return names


def _is_subclass(spec: str, component_class: type) -> bool:
    module, _, qualname = spec.partition(":")
    try:
        cls = importlib.import_module(module)
        for part in qualname.split("."):
            cls = getattr(cls, part)
    except Exception:  # noqa: BLE001 - a class that cannot be imported is not the one wanted
        return False
    return isinstance(cls, type) and issubclass(cls, component_class)


def read_run_description(directory: Path) -> dict:
    """DIR/run.json as a dict ({} when absent or unreadable)."""
    try:
        data = json.loads((Path(directory) / RUN_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def json_safe(value: Any) -> Any:
    """Plain JSON data: numpy scalars and arrays to Python, NaN and infinities to None."""
    if isinstance(value, Mapping):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if hasattr(value, "tolist") and callable(value.tolist):  # numpy arrays and scalars
        return json_safe(value.tolist())
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, (str, int, float, bool)) or value is None:
        return value
    if isinstance(value, Path):
        return str(value)
    return repr(value)


def json_text(data: Mapping[str, Any]) -> str:
    """The text write_json writes for `data` (json_safe, indented, a final line end)."""
    return json.dumps(json_safe(data), indent=2, allow_nan=False) + "\n"


def write_json(path: Path, data: Mapping[str, Any]) -> None:
    """Write JSON atomically (a temporary file renamed over the target); on failure the temporary
    file is removed and ResultsWriteError names the file."""
    path = Path(path)
    temporary = path.with_name(path.name + ".tmp")
    text = json_text(data)
    try:
        temporary.write_text(text, encoding="utf-8")
        os.replace(temporary, path)
    except OSError as error:
        temporary.unlink(missing_ok=True)
        raise ResultsWriteError(error.errno, f"cannot write {path}: {error.strerror}") from None


#: errno values of a full disk (or quota): what the record's reserve is released for
DISK_FULL = (errno.ENOSPC, errno.EDQUOT)
#: bytes reserved for each summary.json the end of a run may write (one written after the
#: loop, one after the plots; a summary of a 30 s walk is about 15 kB)
SUMMARY_RESERVE_BYTES = 1 << 20
RESERVE_FILE = ".record_reserve"


class RecordReserve:
    """Disk space held for a run's final record: DIR/.record_reserve, allocated before the run
    (`make`) and deleted when a final write finds the disk full (`release`) or when the run ends.

    Its size is what the end of a run writes while the former versions still exist (writes are
    atomic renames): two summaries (2 x SUMMARY_RESERVE_BYTES) and run.json once more.
    """

    def __init__(self, directory: Path, run_json_bytes: int):
        self.path = Path(directory) / RESERVE_FILE
        self.size = 2 * SUMMARY_RESERVE_BYTES + int(run_json_bytes)
        self.held = False
        #: the reserve had to be released: the disk filled up during the run
        self.used = False

    def make(self) -> "RecordReserve":
        """Allocate the reserve; ResultsWriteError naming it and the size when the disk has no
        room. A file size limit (EFBIG: RLIMIT_FSIZE, not a full disk) leaves the run without a
        reserve, which the record's small files then do not need."""
        try:
            fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        except OSError as error:
            raise ResultsWriteError(error.errno, f"cannot write {self.path}: "
                                    f"{error.strerror}") from None
        try:
            os.posix_fallocate(fd, 0, self.size)
        except OSError as error:
            os.close(fd)
            self.path.unlink(missing_ok=True)
            if error.errno == errno.EFBIG:
                return self
            raise ResultsWriteError(error.errno, f"cannot reserve {self.size} bytes for the "
                                    f"run's record ({self.path}): {error.strerror}") from None
        os.close(fd)
        self.held = True
        return self

    def release(self) -> bool:
        """Delete the reserve (its space free again); True if there was one to release."""
        self.path.unlink(missing_ok=True)
        released, self.held = self.held, False
        return released


def write_record(path: Path, data: Mapping[str, Any], reserve: RecordReserve | None) -> None:
    """write_json for a file of the run's final record: on a full disk, release the reserve
    (marking it used) and write again; ResultsWriteError naming the file if that fails too."""
    try:
        write_json(path, data)
    except ResultsWriteError as error:
        if error.errno not in DISK_FULL or reserve is None or not reserve.release():
            raise
        reserve.used = True
        write_json(path, data)


def compact_summary(summary: Mapping[str, Any], why: str) -> dict:
    """The summary without what can be long (the components' sections, lists, tables): the
    master's keys and every top-level scalar, with `record_note` saying why."""
    small = {key: value for key, value in summary.items()
             if key in MASTER_KEYS or not isinstance(value, (Mapping, list, tuple))}
    small.pop("components", None)
    small["record_note"] = why
    return small


def write_summary_record(out_dir: Path, summary: dict,
                         reserve: RecordReserve | None) -> dict:
    """Write summary.json (write_record); when even the reserve cannot hold it, its compact
    form. Returns what was written; ResultsWriteError if nothing could be."""
    path = Path(out_dir) / SUMMARY_FILE
    try:
        write_record(path, summary, reserve)
        return summary
    except ResultsWriteError as error:
        if error.errno not in DISK_FULL:
            raise
        small = compact_summary(summary, f"the whole summary did not fit on the disk ({error}); "
                                         "this is its outcome only")
        write_record(path, small, reserve)
        return small


def write_summary(out_dir: Path, keys: Mapping[str, Any], summaries, order, summary_errors,
                  terminate_errors, reserve: RecordReserve | None = None) -> dict:
    """Build summary.json from the run's keys and the components' summaries, write it
    (write_summary_record), return what was written."""
    summary = build_summary(keys, summaries, order)
    if summary_errors:
        summary["summary_errors"] = summary_errors
    if terminate_errors:
        summary["terminate_errors"] = terminate_errors
    return write_summary_record(out_dir, summary, reserve)


def run_keys(system, *, status: str, stop_reason, tick: int, steps_taken: int, wall_time_s: float,
             algorithm: str, engine: str, error) -> dict[str, Any]:
    """The engine-independent keys of summary.json (times in s, from the system's integer ticks)."""
    from biped_cosim.cosim.clock import to_seconds

    keys = {
        "status": status, "stop_reason": stop_reason,
        "sim_time_s": to_seconds(tick), "wall_time_s": wall_time_s,
        "steps_taken": steps_taken,
        "start_time_s": to_seconds(system.start_ticks),
        "stop_time_s": to_seconds(system.stop_ticks),
        "macro_step_s": to_seconds(system.step_ticks),
        "algorithm": algorithm, "engine": engine, "config_file": system.config.file,
        "error": error,
    }
    if system.requested_stop_ticks is not None:
        keys["requested_stop_time_s"] = to_seconds(system.requested_stop_ticks)
        keys["stop_time_note"] = (f"stop_time {to_seconds(system.requested_stop_ticks):g} s is "
                                  f"not on the {to_seconds(system.step_ticks):g} s grid: the run "
                                  f"ends at the first communication point after it, "
                                  f"{to_seconds(system.stop_ticks):g} s")
    return keys


def build_summary(master_keys: Mapping[str, Any], component_summaries: Mapping[str, Mapping],
                  order: Iterable[str]) -> dict:
    """summary.json's content: the master's keys, every component's keys merged at the top level
    (first instance in the stepping order wins a conflict; master keys always win), and each
    component's own summary under "components"."""
    summary = dict(master_keys)
    conflicts = []
    owners: dict[str, str] = {}
    for name in order:
        for key, value in component_summaries.get(name, {}).items():
            if key in MASTER_KEYS:
                conflicts.append(f'{name}: key "{key}" is the master\'s; kept under components '
                                 "only")
            elif key in owners:
                conflicts.append(f'{name}: key "{key}" also given by {owners[key]}; kept '
                                 f"{owners[key]}'s")
            else:
                owners[key] = name
                summary[key] = value
    summary["components"] = {name: dict(component_summaries[name]) for name in order
                             if name in component_summaries}
    if conflicts:
        summary["summary_conflicts"] = conflicts
    return summary
