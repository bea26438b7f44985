"""Atomic file writes, sets of files written as a unit, a lock per results directory,
strict JSON, and the provenance recorded next to every result.

Every I/O failure becomes a UserError naming the file, so the CLI prints one line."""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import hashlib
import json
import math
import os
import platform
import re
import subprocess
import sys
import tempfile
import time
import unicodedata
from importlib import metadata
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Iterator

import gnc_meta
from gnc_meta.common.errors import UserError

if TYPE_CHECKING:
    import pandas as pd


TMP_SUFFIX = ".tmp"  # atomic_write's temporaries: .<name>.<random>.tmp beside the file


class ResultsDirError(UserError, OSError):
    pass


class ResultsDirBusy(UserError):
    pass


class BadResultFile(UserError, ValueError):
    """A results file that cannot be read or does not hold what it should."""


def _reason(exc: BaseException) -> str:
    """Why an I/O call failed, on one line (torch's messages can run to several)."""
    text = getattr(exc, "strerror", None) or str(exc).strip() or type(exc).__name__
    return text.splitlines()[0]


NAME_MAX_BYTES = 255  # the longest file or directory name Linux, macOS and Windows file systems take


def control_characters(text: str) -> list[str]:
    """The control characters (newline, tab, escape, ...) in `text`, as repr()s."""
    return sorted({repr(c) for c in text if unicodedata.category(c) == "Cc"})


def check_file_name(name: str, what: str, suffix: str = "") -> str:
    """A name that becomes the file NAME+suffix: not empty, no folder, not hidden, no control
    character, short enough for NAME+suffix's temporary to be a file name."""
    if not name or "/" in name or name.startswith("."):
        raise UserError(f"{what} must be a plain file name, got {name!r}")
    if control_characters(name):
        raise UserError(f"{what} must not hold control characters ({', '.join(control_characters(name))}), "
                        f"got {name!r}")
    # atomic_write's temporary, .NAME+suffix.<8 random>.tmp, is the longest name it becomes
    most = NAME_MAX_BYTES - len(os.fsencode(f".{suffix}.12345678{TMP_SUFFIX}"))
    if len(os.fsencode(name)) > most:
        raise UserError(f"{what} is {len(os.fsencode(name))} bytes long, more than the {most} its files' names "
                        f"leave room for (a name is at most {NAME_MAX_BYTES} bytes); choose a shorter one")
    return name


def check_dir_option(path: str, option: str) -> str:
    """The text of a directory option (--results-dir): not empty (it would mean the current
    directory) and no component longer than a file name may be."""
    if not path.strip():
        raise UserError(f"{option} must name a directory, got {path!r} (pass {option} . for the current one)")
    for part in Path(path).parts:
        if len(os.fsencode(part)) > NAME_MAX_BYTES:
            raise UserError(f"{option}: the component {part[:20]}... is {len(os.fsencode(part))} bytes long, more "
                            f"than a directory name may be ({NAME_MAX_BYTES})")
    return path


def ensure_dir(path: Path) -> Path:
    """Create `path` (and parents); a clear error if it cannot be written."""
    if path.exists() and not path.is_dir():
        raise ResultsDirError(f"{path} is a file, not a directory; remove it or pass another --results-dir")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ResultsDirError(f"cannot create directory {path}: {exc.strerror}") from None
    if not os.access(path, os.W_OK):
        raise ResultsDirError(f"results directory {path} is not writable; pass --results-dir DIR")
    return path


def _write_temporary(path: Path, write: Callable[[Path], None]) -> Path:
    """write(tmp) on a new temporary file beside `path`; the temporary's path. On failure
    (disk full, ...) the temporary is removed and the error names `path`."""
    ensure_dir(path.parent)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=TMP_SUFFIX, dir=path.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        write(tmp_path)
        os.chmod(tmp_path, 0o644)  # mkstemp makes 0600; results are for everyone to read
    except (OSError, RuntimeError) as exc:  # torch.save reports a full disk as a RuntimeError
        tmp_path.unlink(missing_ok=True)
        raise ResultsDirError(f"cannot write {path}: {_reason(exc)}; free some disk space or "
                              "pass --results-dir DIR") from None
    except BaseException:
        tmp_path.unlink(missing_ok=True)
        raise
    return tmp_path


def _rename(tmp: Path, path: Path) -> None:
    try:
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise ResultsDirError(f"cannot write {path}: {_reason(exc)}") from None


def atomic_write(path: Path, write: Callable[[Path], None]) -> None:
    """Call write(tmp) on a temporary file beside `path`, then rename it onto
    `path`, so a reader never sees a half-written file."""
    _rename(_write_temporary(path, write), path)


def write_set(directory: Path, files: dict[str, bytes], marker: str) -> None:
    """Write several files of `directory` as one set. Every file is first written in full
    to a temporary; then `marker` (the file whose presence says the set exists) is
    removed, the others are renamed into place and `marker` comes last. A kill at any
    point leaves either the old set, the new set, or no marker: never a mixed set."""
    temporaries = {}
    try:
        for name, data in files.items():
            temporaries[name] = _write_temporary(directory / name, lambda p, d=data: p.write_bytes(d))
    except BaseException:
        for tmp in temporaries.values():
            tmp.unlink(missing_ok=True)
        raise
    (directory / marker).unlink(missing_ok=True)
    try:
        for name in sorted(files, key=lambda n: n == marker):
            _rename(temporaries.pop(name), directory / name)
    finally:  # what a failed rename left (a kill leaves them to remove_stale_temporaries)
        for tmp in temporaries.values():
            tmp.unlink(missing_ok=True)


def remove_stale_temporaries(directory: Path) -> None:
    """Delete the temporaries a killed writer left in `directory` (call with its lock held)."""
    for tmp in directory.glob(f".*{TMP_SUFFIX}"):
        with contextlib.suppress(OSError):
            tmp.unlink()


@contextlib.contextmanager
def dir_lock(directory: Path) -> Iterator[None]:
    """Hold the lock of one results directory, so two commands never write it at once.
    flock on the directory itself: the kernel releases it when the process ends, even
    by kill -9, and no lock file is left behind. Stale temporaries are removed."""
    try:
        fd = os.open(directory, os.O_RDONLY | os.O_DIRECTORY)
    except OSError as exc:
        raise ResultsDirError(f"cannot open results directory {directory}: {_reason(exc)}") from None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise ResultsDirBusy(f"{directory} is in use by another gnc-meta command; wait for it to "
                                 "finish, or pass --results-dir DIR to write elsewhere") from None
        remove_stale_temporaries(directory)
        yield
    finally:
        os.close(fd)  # releases the lock


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def csv_text(frame: pd.DataFrame, float_format: str = "%.6g") -> str:
    """`frame.to_csv(index=False, float_format=float_format)`, the same text 2 to 3x faster:
    pandas formats each value through several layers of Python; here a column is one list
    comprehension. Frames it does not handle the same way (text that would need quoting,
    other column types) go through pandas."""
    import numpy as np

    if any(_CSV_SPECIAL.search(str(name)) for name in frame.columns):
        return frame.to_csv(index=False, float_format=float_format)
    columns = []
    for name in frame.columns:
        values = frame[name].to_numpy()
        kind = values.dtype.kind
        if kind == "f":
            text = [float_format % v for v in values.tolist()]
            for i in np.flatnonzero(np.isnan(values)):
                text[i] = ""  # pandas writes NaN as an empty field
        elif kind in "iub":
            text = [str(v) for v in values.tolist()]
        elif kind in "OUT" and all(isinstance(v, str) and not _CSV_SPECIAL.search(v) for v in values.tolist()):
            text = values.tolist()
        else:
            return frame.to_csv(index=False, float_format=float_format)
        columns.append(text)
    lines = [",".join(map(str, frame.columns))] + list(map(",".join, zip(*columns)))
    return "\n".join(lines) + "\n"


_CSV_SPECIAL = re.compile(r'[,"\r\n]')


def write_text(path: Path, text: str) -> None:
    atomic_write(path, lambda p: p.write_text(text))


def to_jsonable(obj: Any) -> Any:
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    return obj


def _finite_or_null(obj: Any) -> Any:
    """NaN and infinities as null: strict JSON has no spelling for them."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _finite_or_null(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_finite_or_null(v) for v in obj]
    return obj


def json_text(data: Any) -> str:
    """Strict JSON (never a bare NaN), indented, one trailing newline."""
    return json.dumps(_finite_or_null(to_jsonable(data)), indent=2, sort_keys=False, allow_nan=False) + "\n"


def write_json(path: Path, data: Any) -> None:
    write_text(path, json_text(data))


def read_json(path: Path, fix: str = "delete it and run the command that writes it again") -> Any:
    """The JSON in `path`; a BadResultFile naming the file (and `fix`) if it cannot be read."""
    try:
        return json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise BadResultFile(f"cannot read {path} ({_reason(exc)}); {fix}") from None


def read_csv(path: Path, columns: tuple[str, ...], fix: str = "delete it and run the command that writes it again"):
    """The table in CSV file `path`, which must have `columns`; a BadResultFile naming the file otherwise."""
    import pandas as pd

    try:
        frame = pd.read_csv(path)
    except (OSError, UnicodeDecodeError, ValueError, EOFError) as exc:  # pandas' parser errors are ValueErrors
        raise BadResultFile(f"cannot read {path} ({_reason(exc)}); {fix}") from None
    if frame.empty:
        raise BadResultFile(f"{path} holds no rows; {fix}")
    missing = [c for c in columns if c not in frame]
    if missing:
        raise BadResultFile(f"{path} lacks column(s) {', '.join(missing)}; {fix}")
    not_numbers = [c for c in columns if not pd.api.types.is_numeric_dtype(frame[c])]
    if not_numbers:
        raise BadResultFile(f"{path} has values that are not numbers in column(s) {', '.join(not_numbers)}; {fix}")
    return frame


def available_memory_bytes() -> int:
    """Memory available to a new allocation: MemAvailable on Linux, else physical memory."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


def check_memory(count: int, bytes_each: int, what: str, fix: str, error: type[Exception] = UserError) -> None:
    """Refuse, before allocating, `count` items (`what`) of `bytes_each` that would not fit in the
    available memory; `fix` says what to do, with {most}: how many would fit."""
    need, have = count * bytes_each, available_memory_bytes()
    if need > have:
        raise error(f"{count:,} {what} need about {need / 2**30:,.1f} GiB of memory and {have / 2**30:,.1f} GiB "
                    f"is available; " + fix.format(most=have // bytes_each))


def code_version() -> dict[str, Any]:
    """Package version and, when run from a git checkout, the commit and whether it was dirty."""
    info: dict[str, Any] = {"package": gnc_meta.__version__}
    root = Path(__file__).resolve().parent.parent
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True,
                                text=True, timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", "gnc_meta"],
                               cwd=root, capture_output=True, text=True, timeout=10, check=True).stdout.strip()
        info.update(commit=commit, dirty=bool(dirty))
    except (OSError, subprocess.SubprocessError):
        info.update(commit=None, dirty=None)
    return info


MANIFEST_STAGES = ("train", "evaluate", "tune-drdv", "table", "altimeter-accuracy", "report")


def manifest(stage: str, config: dict[str, Any], timing: dict[str, Any], files: dict[str, bytes]) -> dict[str, Any]:
    """The one manifest format every stage writes beside its results: what ran (`stage`, its
    configuration), on which code and machine, how long it took (`timing`, with wall_s), when
    it finished, and the sha256 of each file it wrote (`files`: name -> bytes)."""
    if stage not in MANIFEST_STAGES:
        raise ValueError(f"unknown stage {stage!r}")
    return {"stage": stage, **config, "code": code_version(), "environment": environment(), "timing": timing,
            "finished_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "files": {name: sha256(data) for name, data in files.items()}}


def environment() -> dict[str, Any]:
    versions = {}
    for pkg in ("torch", "numpy", "pandas", "gymnasium", "typer", "rich", "trimesh", "embreex"):
        try:
            versions[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            versions[pkg] = None
    env = {"python": platform.python_version(), "platform": platform.platform(),
           "cpus": os.cpu_count(), "cpu": cpu_model(), "packages": versions}
    torch = sys.modules.get("torch")  # never imported here: `table` writes manifests without it
    if torch is not None:
        # The kernels torch and MKL pick for this CPU set the last bits of float32 results: a
        # learned row re-evaluated on another kind of CPU agrees to float tolerance, not byte
        # for byte (docs/findings.md, "Another CPU").
        env["torch_cpu_capability"] = torch.backends.cpu.get_cpu_capability()
        env["torch_threads"] = torch.get_num_threads()  # on some CPUs it too sets the last bits
    return env


def cpu_model() -> str:
    """The CPU's model name (Linux /proc/cpuinfo; elsewhere platform.processor())."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"
