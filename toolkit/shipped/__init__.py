"""The shipped rule specs, templates and experiments, wherever the toolkit is installed.

In a source checkout (and an editable install) they are the repository's `rulespecs/`,
`templates/` and `experiments/`. A wheel (`pip install .`) carries copies inside this package
(pyproject.toml maps those folders to `toolkit.shipped.*`), so the defaults of the commands
(`toolkit build-dataset` with no spec, the shipped rules, descriptors, templates, scenarios)
are found from any working directory. The checkout wins where both exist: its files are the
ones being edited.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

FOLDERS = ("rulespecs", "templates", "experiments")
CHECKOUT = Path(__file__).resolve().parents[2]


def root() -> Path:
    """The folder that holds rulespecs/, templates/ and experiments/."""
    if all((CHECKOUT / f).is_dir() for f in FOLDERS) and (CHECKOUT / "pyproject.toml").is_file():
        return CHECKOUT
    return Path(str(resources.files(__name__)))


def shipped(*parts: str) -> Path:
    """A shipped file or folder, e.g. `shipped("rulespecs", "deconfliction.yaml")`."""
    return root().joinpath(*parts)


__all__ = ["FOLDERS", "root", "shipped"]
