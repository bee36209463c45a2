"""Reading the user's files: parameter files and recorded walks (the pure layers parse text).

Every failure is a one-line error naming the file and the reason (ParameterError,
TrajectoryError), never a traceback.
"""

from __future__ import annotations

import csv
from contextlib import contextmanager
from pathlib import Path

from controller.control.recorded import Recording, RecordedTrajectory, parse_recording
from controller.control.trajectories import TrajectoryError
from controller.model.params import OrthosisParams, ParameterError, default_params, params_from_toml


def load_params(path: str | Path | None = None) -> OrthosisParams:
    """Load and validate a TOML parameter file; ``None`` gives the built-in reference orthosis."""
    if path is None:
        return default_params()
    source = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as error:
        raise ParameterError(f"cannot read parameter file {source}: {error.strerror or error}") from None
    except UnicodeDecodeError as error:
        raise ParameterError(f"parameter file {source} is not UTF-8 text (byte 0x{error.object[error.start]:02x} "
                             f"at position {error.start}); save it as UTF-8 TOML") from None
    return params_from_toml(text, source)


def read_recording(path: str | Path) -> Recording:
    """Read a recorded walk (shared FORMATS.md, "Recorded trajectory") into the orthosis convention.

    Raises TrajectoryError with a one-line message for a missing or unreadable file, missing
    columns, a non-numeric, empty, NaN or infinite value (column, line, row and time named), a
    time that does not strictly increase (row named) and fewer than 3 samples.
    """
    path = Path(path)
    with open_csv(path, "recording", TrajectoryError, missing="recording file") as reader:
        return parse_recording(reader, path.name)


@contextmanager
def open_csv(path: str | Path, what: str, error: type[Exception], missing: str | None = None):
    """A csv.reader over a user's file (a byte-order mark at its start is skipped: spreadsheet
    exports often have one). Every failure of the file, also while its rows are read in the
    ``with`` block, is ``error`` with one line naming it as ``what`` ("recording", "bench file";
    ``missing`` for a file that is not there): missing, a folder, not UTF-8, not CSV, unreadable."""
    path = Path(path)
    try:
        with path.open("r", newline="", encoding="utf-8-sig") as handle:
            yield csv.reader(handle)
    except FileNotFoundError:
        raise error(f"{missing or what} not found: {path}") from None
    except IsADirectoryError:
        raise error(f"cannot read {what} {path}: it is a folder, not a CSV file") from None
    except UnicodeDecodeError as exc:
        raise error(f"{what} {path.name} is not a UTF-8 text CSV file ({exc.reason})") from None
    except csv.Error as exc:
        raise error(f"{what} {path.name} is not a valid CSV file: {exc}") from None
    except OSError as exc:
        raise error(f"cannot read {what} {path}: {exc.strerror or exc}") from None


def recorded_trajectory_from_file(path: str | Path, period_s: float | None = None,
                                  harmonics: int | None = None) -> RecordedTrajectory:
    """A recorded walk from a motion-lab CSV file, fitted and ready to replay."""
    return RecordedTrajectory.from_recording(read_recording(path), period_s, harmonics)
