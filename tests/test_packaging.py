"""What ``pip install .`` ships: pyproject's explicit package list and data globs against the tree.

setuptools installs only the packages ``[tool.setuptools] packages`` names and, in them, only the
data files its ``package-data`` globs match; a new subpackage or world file left out of either
works in the editable install (which reads the source tree) and is missing from a built wheel.
"""
import fnmatch
import tomllib
from pathlib import Path

from envs.world import BUILTIN_FILES

ROOT = Path(__file__).resolve().parents[1]
TOP = ("gcgjax", "envs", "experiments")  # the importable top-level folders (the brief's layout)


def _setuptools() -> dict:
    with open(ROOT / "pyproject.toml", "rb") as f:
        return tomllib.load(f)["tool"]["setuptools"]


def _code_folders() -> set[str]:
    """Dotted names of the folders under TOP that hold Python modules."""
    return {".".join(d.relative_to(ROOT).parts) for top in TOP
            for d in [ROOT / top, *(ROOT / top).rglob("*")]
            if d.is_dir() and "__pycache__" not in d.parts and any(d.glob("*.py"))}


def test_every_folder_of_modules_is_a_listed_package():
    listed = set(_setuptools()["packages"])
    assert _code_folders() <= listed, sorted(_code_folders() - listed)
    # and no listed package is a folder that is gone
    assert all((ROOT / p.replace(".", "/")).is_dir() for p in listed), sorted(listed)


def test_every_world_file_matches_the_package_data_globs():
    globs = _setuptools()["package-data"]["envs.assets"]
    worlds = sorted(p.name for p in (ROOT / "envs" / "assets").iterdir() if p.is_file())
    assert {"car.xml", *BUILTIN_FILES.values()} <= set(worlds)  # the files the env code opens
    missed = [w for w in worlds if not any(fnmatch.fnmatch(w, g) for g in globs)]
    assert not missed, f"not shipped by package-data {globs}: {missed}"
