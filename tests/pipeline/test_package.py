"""The package as a user installs it: ``pip install .`` (not editable) into a fresh venv, then
``socialav --version`` and ``socialav run-all --quick`` from an empty folder (issue 14).

The bundled datasets are package data (``socialav.datasets``); the installed command must find
them without the checkout. The slow test builds a real wheel and installs every dependency
(from pip's cache or the configured index), about a minute and a half on 2 cores.
"""

from __future__ import annotations

import os
import subprocess
import sys
import venv
from pathlib import Path

import pytest
from socialav.pipeline.run_all import DEMOS_FILE, NGSIM_FILE, bundled_datasets
from typer.testing import CliRunner

import socialav

ROOT = Path(__file__).resolve().parents[2]


def test_bundled_datasets_are_package_data() -> None:
    folder = bundled_datasets()
    for name in (NGSIM_FILE, DEMOS_FILE, "ngsim_synthetic_truth.json", "README.md"):
        assert (folder / name).is_file(), name
    assert "sim_demos.csv" in (folder / "README.md").read_text()


def test_version_option() -> None:
    from socialav.pipeline.cli import app

    done = CliRunner().invoke(app, ["--version"])
    assert done.exit_code == 0, done.output
    assert done.output.strip() == f"socialav {socialav.__version__}"


@pytest.mark.slow
def test_pip_install_then_run_all_quick_from_an_empty_folder(tmp_path: Path) -> None:
    env_dir = tmp_path / "venv"
    venv.create(env_dir, with_pip=True)
    py = env_dir / "bin" / "python"
    env = {k: v for k, v in os.environ.items() if k not in ("VIRTUAL_ENV", "PYTHONPATH")}
    env["PIP_DISABLE_PIP_VERSION_CHECK"] = "1"
    install = subprocess.run([str(py), "-m", "pip", "install", "-q", str(ROOT)], env=env,
                             capture_output=True, text=True, timeout=600)
    assert install.returncode == 0, install.stdout + install.stderr
    exe = env_dir / "bin" / "socialav"
    empty = tmp_path / "empty"
    empty.mkdir()

    version = subprocess.run([str(exe), "--version"], cwd=empty, env=env,
                             capture_output=True, text=True, timeout=60)
    assert version.returncode == 0, version.stderr
    assert version.stdout.strip() == f"socialav {socialav.__version__}"

    # The installed package, not this checkout, is what runs.
    where = subprocess.run([str(py), "-c", "import socialav.datasets as d; print(d.__file__)"],
                           cwd=empty, env=env, capture_output=True, text=True, timeout=60)
    assert where.returncode == 0, where.stderr
    assert Path(where.stdout.strip()).is_relative_to(env_dir), where.stdout

    # --max-steps keeps the smoke run short; every stage still runs on the packaged data.
    done = subprocess.run([str(exe), "run-all", "--quick", "--max-steps", "150", "--workers",
                           "2"], cwd=empty, env=env, capture_output=True, text=True,
                          timeout=600)
    assert done.returncode == 0, done.stdout + done.stderr
    assert (empty / "socialav-out" / "report" / "report.md").is_file()
    assert (empty / "socialav-out" / "socialav.duckdb").is_file()
    assert sys.executable != str(py)
