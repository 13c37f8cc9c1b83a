"""An output folder claimed before any work and filled beside it, so a finished run is never lost.

`StagedOutput(target)` refuses, at once, a target that exists and is not empty or cannot be
created (`afile/sub`, `/proc/x`): `ConfigError`, before a trial has run. The outputs are then
written into a hidden sibling folder on the same file system, which is renamed onto the target
only when every output is in it: a `--out` folder is either complete or absent. If a write fails
late (disk full, folder removed), the other outputs are still written and the sibling is kept;
`OutputWriteError` names what failed and where the rest is. Some outputs may be written ahead of
the others (`write`: the first trial's figures while later trials run); whatever goes wrong
there is reported only after `commit` has written the rest, so it never costs the results.
"""

from __future__ import annotations

import os
import secrets
import shutil
from collections.abc import Callable, Sequence
from pathlib import Path

from dcl_hil.errors import ConfigError, DclHilError

Writer = tuple[str, Callable[[Path], object]]  # (what it writes, write it into this folder)
Progress = Callable[[int, int, str], None]  # (outputs done, outputs in all, the one being written)


class OutputWriteError(DclHilError):
    """Some outputs could not be written; the message says which and where the others are."""


class StagedOutput:
    """Use as `with StagedOutput(out) as stage: … stage.commit(writers)`."""

    def __init__(self, target: str | Path, field: str = "--out") -> None:
        self.target, self.field = Path(target), field
        self._made: list[Path] = []
        path = Path(os.path.abspath(self.target))  # `.` and `x/..` have a real name and parent
        self._final, self._committed = path, False
        self._failed: list[str] = []  # outputs whose write failed (OSError), for `commit`
        self._deferred: Exception | None = None  # an unforeseen failure of `write`
        self._written = 0  # outputs `write` has handled (for the progress's count)
        try:
            self._check(path)
            self._make_parents(path.parent)
            self.path = self._make_sibling(path)
        except OSError as exc:
            self._remove_parents()
            raise ConfigError(
                field, f"cannot write {str(self.target)!r}: {exc.strerror or exc}"
            ) from None

    def _check(self, path: Path) -> None:
        shown = repr(str(self.target))
        if path.is_dir() and any(path.iterdir()):
            raise ConfigError(self.field, f"{shown} exists and is not empty; choose another")
        if path.exists() and not path.is_dir():
            raise ConfigError(self.field, f"{shown} exists and is not a folder")

    def _make_parents(self, parent: Path) -> None:
        """Create the missing folders above the target, remembering them to undo an abort."""
        missing = []
        while not parent.exists():
            missing.append(parent)
            parent = parent.parent
        if not parent.is_dir():
            raise ConfigError(self.field, f"{str(parent)!r} is a file, not a folder")
        for folder in reversed(missing):
            folder.mkdir()
            self._made.append(folder)

    @staticmethod
    def _make_sibling(path: Path) -> Path:
        """A new hidden folder beside `path` (mode from the umask, as the target's would be)."""
        for _ in range(16):
            sibling = path.with_name(f".{path.name}.partial-{secrets.token_hex(4)}")
            try:
                sibling.mkdir()
            except FileExistsError:
                continue
            return sibling
        raise FileExistsError(f"no free name for a folder beside {path}")

    def _remove_parents(self) -> None:
        for folder in reversed(self._made):
            try:
                folder.rmdir()
            except OSError:
                return

    def _write(self, name: str, write: Callable[[Path], object]) -> None:
        try:
            write(self.path)
        except OSError as exc:
            self._failed.append(f"{name} ({exc.strerror or exc})")

    def write(
        self, writers: Sequence[Writer], progress: Progress | None = None, later: int = 0
    ) -> None:
        """Write these outputs now, ahead of `commit` (which reports their failures); `later`
        outputs will follow in `commit` (the progress counts them all)."""
        total = self._written + len(writers) + later
        for name, write in writers:
            if self._deferred is not None:
                return
            if progress is not None:
                progress(self._written, total, name)
            try:
                self._write(name, write)
            except Exception as exc:  # raised by `commit`, once the other outputs are written
                self._deferred = exc
            self._written += 1

    def commit(self, writers: Sequence[Writer], progress: Progress | None = None) -> Path:
        """Write these outputs, then move the folder into place (unless one of them or of
        `write`'s failed); returns the target."""
        ahead, total = self._written, self._written + len(writers)
        for k, (name, write) in enumerate(writers):
            if progress is not None:
                progress(ahead + k, total, name)
            self._write(name, write)
        if progress is not None:
            progress(total, total, "")
        self._committed = True
        if self._deferred is not None:
            self._deferred.add_note(f"dcl-hil: the outputs written so far are in {self.path}/")
            raise self._deferred
        if self._failed:
            raise OutputWriteError(
                f"could not write {', '.join(self._failed)}; the other outputs are in {self.path}/"
            )
        try:
            os.rename(self.path, self._final)
        except OSError as exc:
            raise OutputWriteError(
                f"could not move the outputs to {self.target} ({exc.strerror or exc}); "
                f"they are in {self.path}/"
            ) from None
        return self.target

    def __enter__(self) -> StagedOutput:
        return self

    def __exit__(self, exc_type: object, exc: BaseException | None, tb: object) -> None:
        if self._committed:  # (also when the caller and `run_experiment` both hold it)
            return
        self._committed = True
        if any(self.path.iterdir()):  # a writer failed in an unforeseen way: keep what it wrote
            if exc is not None:
                exc.add_note(f"dcl-hil: the outputs written so far are in {self.path}/")
            return
        shutil.rmtree(self.path, ignore_errors=True)
        self._remove_parents()
