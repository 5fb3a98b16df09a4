"""The scenario files shipped with the package (``scenario/files/``; ``scenarios/`` at the repository root)."""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path

PAPER_SCENARIOS = (
    "paper-pe-dynamic",
    "paper-pe-adaptive",
    "paper-vanishing-dynamic",
    "paper-vanishing-adaptive",
)


def scenarios_dir() -> Path:
    """Folder holding the bundled ``*.toml`` scenarios (inside the installed package)."""
    return Path(str(files("leaderfollower.scenario") / "files"))


def bundled_scenarios() -> list[Path]:
    """Every bundled scenario file: the paper's four first, then the examples by name."""
    folder = scenarios_dir()
    paper = [folder / f"{name}.toml" for name in PAPER_SCENARIOS]
    others = sorted(path for path in folder.glob("*.toml") if path not in paper)
    return paper + others


def bundled_scenario(name: str) -> Path:
    """Path of the bundled scenario ``name`` (without ``.toml``)."""
    path = bundled_path(name)
    if path is None:
        known = ", ".join(p.stem for p in bundled_scenarios())
        raise FileNotFoundError(f"no bundled scenario '{name}' (bundled: {known})")
    return path


def bundled_path(name: str) -> Path | None:
    """The bundled scenario called ``name`` (``paper-pe-adaptive`` or ``paper-pe-adaptive.toml``),
    or None when ``name`` is a path or names no bundled scenario."""
    if not name or "/" in name or "\\" in name or name.startswith("."):
        return None
    path = scenarios_dir() / (name if name.endswith(".toml") else f"{name}.toml")
    return path if path.is_file() else None
