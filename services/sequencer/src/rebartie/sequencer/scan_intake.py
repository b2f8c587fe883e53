"""An uploaded scan's reading options: the params' `scan_options` and a depth image's
camera intrinsics file, checked against the scan's format at intake, the intrinsics kept
beside the saved scan (`<id>.json` or `<id>.yaml` next to `<id>.png`), and both applied
whenever the job's scan is read again (the runner, the plan export)."""

from __future__ import annotations

import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from rebartie.sequencer.jobs import JobParams, ScanSelection
from rebartie.shared.errors import ScanError
from rebartie.shared.scan_io.common import scan_format
from rebartie.shared.scan_io.depth import DEPTH_EXTENSIONS
from rebartie.shared.scan_io.options import ScanOptions
from rebartie.shared.scan_io.rosbag import BAG_EXTENSIONS

INTRINSICS_EXTENSIONS = (".json", ".yaml", ".yml")
_BAG_FIELDS = ("topic", "message", "time_s")


@dataclass(frozen=True)
class IntrinsicsUpload:
    """A camera intrinsics file sent with a depth image: its name and bytes."""

    filename: str
    data: bytes

    @property
    def suffix(self) -> str:
        """The file's extension: .json (camera JSON) or .yaml/.yml (camera_info)."""
        suffix = Path(self.filename).suffix.lower()
        if suffix not in INTRINSICS_EXTENSIONS:
            known = ", ".join(INTRINSICS_EXTENSIONS)
            raise ScanError(f"intrinsics {self.filename!r}: not a camera file ({known})")
        return suffix


def check_fit(filename: str, selection: ScanSelection | None, intrinsics) -> None:
    """ScanError naming an option that does not apply to the scan `filename`: a bag's
    topic, message or time on another format, an E57 scan index on another, intrinsics
    with anything but a depth image."""
    suffix = scan_format(filename)
    if selection is not None:
        given = selection.model_fields_set
        for field in _BAG_FIELDS:
            if field in given and suffix not in BAG_EXTENSIONS:
                bags = ", ".join(BAG_EXTENSIONS)
                raise ScanError(f"scan_options.{field} applies to ROS bags ({bags}), not {suffix}")
        if "scan" in given and selection.scan and suffix != ".e57":
            raise ScanError(f"scan_options.scan applies to E57 files, not {suffix}")
    if intrinsics is not None and suffix not in DEPTH_EXTENSIONS:
        depth = ", ".join(DEPTH_EXTENSIONS)
        raise ScanError(f"intrinsics apply to depth images ({depth}), not {suffix}")


def reader_options(params: JobParams, intrinsics_path: Path | None = None) -> ScanOptions:
    """The scan reader's options of a job's params, with its intrinsics file if any."""
    pick = params.scan_options or ScanSelection()
    return ScanOptions(pick.topic, pick.message, pick.time_s, pick.scan, intrinsics_path)


@contextmanager
def intake_options(params: JobParams, intrinsics: IntrinsicsUpload | None) -> Iterator[ScanOptions]:
    """The reader options of an upload, its intrinsics in a temporary file while open."""
    if intrinsics is None:
        yield reader_options(params)
        return
    with tempfile.TemporaryDirectory(prefix="rebartie-intrinsics-") as folder:
        path = Path(folder) / f"intrinsics{intrinsics.suffix}"
        path.write_bytes(intrinsics.data)
        yield reader_options(params, path)


def keep_intrinsics(scan_path: Path, intrinsics: IntrinsicsUpload | None) -> None:
    """Save the intrinsics beside the job's saved scan (see `intrinsics_beside`)."""
    if intrinsics is not None:
        scan_path.with_suffix(intrinsics.suffix).write_bytes(intrinsics.data)


def discard_scan(scan_path: Path) -> None:
    """Remove a saved scan that no job took, and its intrinsics."""
    intrinsics = intrinsics_beside(scan_path)
    if intrinsics is not None:
        intrinsics.unlink(missing_ok=True)
    scan_path.unlink(missing_ok=True)


def intrinsics_beside(scan_path: str | Path) -> Path | None:
    """The intrinsics file kept beside a job's saved depth image, if there is one."""
    scan_path = Path(scan_path)
    if scan_path.suffix.lower() not in DEPTH_EXTENSIONS:
        return None
    beside = (scan_path.with_suffix(suffix) for suffix in INTRINSICS_EXTENSIONS)
    return next((path for path in beside if path.is_file()), None)


def job_reader_options(params: JobParams, scan_path: str | Path) -> ScanOptions:
    """The reader options a job's saved scan is read with."""
    return reader_options(params, intrinsics_beside(scan_path))
