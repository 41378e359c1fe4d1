"""Shared fixtures: the repository, the command-line binary, a small plan made by both."""

from __future__ import annotations

import json
import os
import pathlib
import subprocess

import pytest

import flexpath

REPO = pathlib.Path(__file__).resolve().parents[2]

# The default grid on the paper circle (d = 1, about 2.5 s to plan here); coarser q7 grids
# have no plan at all on this path (joint 7 cannot move one sample per step).
SMALL: dict = {}
SMALL_CLI: list = []


def flexpath_bin() -> pathlib.Path:
    """The `flexpath` binary of this checkout (FLEXPATH_BIN, or target/release/flexpath)."""
    env = os.environ.get("FLEXPATH_BIN")
    target = pathlib.Path(os.environ.get("CARGO_TARGET_DIR", REPO / "target"))
    path = pathlib.Path(env) if env else target / "release" / "flexpath"
    if not path.exists():
        pytest.fail(
            f"the flexpath binary is not at {path}: run `cargo build --release -p flexpath-cli` "
            "(or set FLEXPATH_BIN)"
        )
    return path


def cli(*args: str, cwd: pathlib.Path) -> str:
    out = subprocess.run(
        [str(flexpath_bin()), *args], cwd=cwd, capture_output=True, text=True
    )
    assert out.returncode == 0, f"flexpath {' '.join(args)} failed:\n{out.stderr}"
    return out.stdout


@pytest.fixture(scope="session")
def work(tmp_path_factory: pytest.TempPathFactory) -> pathlib.Path:
    return tmp_path_factory.mktemp("flexpath")


@pytest.fixture(scope="session")
def cli_plan(work: pathlib.Path) -> tuple[pathlib.Path, dict]:
    """The small plan made by `flexpath plan`, and its --json summary."""
    out = cli("plan", *SMALL_CLI, "--out", "cli.fxp", "--json", cwd=work)
    return work / "cli.fxp", json.loads(out)


@pytest.fixture(scope="session")
def py_plan() -> flexpath.Plan:
    """The same small plan made through the Python API."""
    return flexpath.plan("panda", "paper-circle", **SMALL)
