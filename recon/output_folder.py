"""Output folders a command may fill: the toolkit's own (marked) or new and empty ones, never a
folder of the user's whose files outputs of the same names would replace."""
from __future__ import annotations

from pathlib import Path


OUTPUT_MARK = ".gsmocap-output"


def check_output_folder(dest: str | Path, owner: str | Path | None = None) -> None:
    """InputError naming ``dest`` when it is a folder that holds files a command of this toolkit
    did not write there (no ``OUTPUT_MARK`` in it): writing pictures or tables of the same names
    would replace the user's. A folder inside ``owner`` (a run folder: the default destination)
    is the toolkit's own. Checks only; ``claim_output_folder`` makes the folder once every check passed."""
    from .errors import InputError

    d = Path(dest)
    if owner is not None and d.resolve().is_relative_to(Path(owner).resolve()):
        return
    if d.is_dir() and any(d.iterdir()) and not (d / OUTPUT_MARK).is_file():
        raise InputError(d, "holds files this toolkit did not write, which outputs of the same names would replace: "
                            "give an empty or new folder")


def claim_output_folder(dest: str | Path) -> Path:
    """``dest`` made (with its parents) and marked as this toolkit's output folder."""
    d = Path(dest)
    d.mkdir(parents=True, exist_ok=True)
    if not (d / OUTPUT_MARK).is_file():
        (d / OUTPUT_MARK).write_text("written by gsmocap (recon/track); outputs here may be replaced by a rerun\n")
    return d
