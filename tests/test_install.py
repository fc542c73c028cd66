"""A regular install works outside the checkout: the project is built and
installed the way pip installs a wheel (not editable) into a temporary
folder, then run from another directory, where nothing of the checkout is
on the path. The shipped hands, meshes and default configs must come from
the installed package."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import jax
import pytest

ROOT = Path(__file__).resolve().parents[1]

FACTS = """
import json, sys
import jaxgrasp
from jaxgrasp.robot import hand, objects
meshes = {name: objects.parse_object_spec(name).mesh.num_faces
          for name in ("egg", "puck", "egg.stl", "mesh:path=puck.stl")}
print(json.dumps({"package": jaxgrasp.__file__,
                  "joints": {name: hand.load_hand(name).mj.nq
                             for name in ("kanazawa_standin", "shadow")},
                  "shipped": sorted(objects.shipped_objects()), "faces": meshes}))
"""


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(site folder, a working directory outside the checkout, environment)."""
    tmp = tmp_path_factory.mktemp("install")
    source = tmp / "source"
    # What a source distribution holds: the package and its build files.
    shutil.copytree(ROOT / "jaxgrasp", source / "jaxgrasp",
                    ignore=shutil.ignore_patterns("__pycache__"))
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, source / name)
    site = tmp / "site"
    # pip's own way: an isolated build (setuptools from the configured index)
    # into a wheel, installed into `site`; the dependencies are this Python's.
    proc = subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps",
                           "--target", str(site), str(source)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-3000:]
    work = tmp / "elsewhere"
    work.mkdir()
    env = dict(os.environ, PYTHONPATH=str(site))
    # The suite's persistent compilation cache (conftest sets it through
    # jax.config, which a subprocess does not inherit).
    if jax.config.jax_compilation_cache_dir:
        env["JAX_COMPILATION_CACHE_DIR"] = jax.config.jax_compilation_cache_dir
    return site, work, env


def run(installed, *args):
    site, work, env = installed
    proc = subprocess.run([sys.executable, *args], cwd=work, env=env, capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc.stdout


def test_the_wheel_holds_the_data_and_no_checkout_path(installed):
    site, _, _ = installed
    shipped = sorted(p.relative_to(site / "jaxgrasp" / "data").as_posix()
                     for p in (site / "jaxgrasp" / "data").rglob("*") if p.is_file()
                     and p.suffix != ".pyc")
    assert shipped == ["__init__.py", "hands/kanazawa_standin.xml", "objects/egg.stl",
                       "objects/puck.stl"]


def test_hands_and_meshes_load_from_the_installed_package(installed):
    """The stand-in, the Shadow hand (from the mujoco-mjx wheel) and the shipped
    meshes, by name, file name and mesh:path=: as in the checkout."""
    from jaxgrasp.robot import hand, objects

    facts = json.loads(run(installed, "-c", FACTS))
    assert facts["package"].startswith(str(installed[0])), facts["package"]
    assert facts["joints"] == {name: hand.load_hand(name).mj.nq
                               for name in ("kanazawa_standin", "shadow")}
    assert facts["joints"]["kanazawa_standin"] == 12
    assert facts["shipped"] == ["egg", "puck"]
    faces = objects.parse_object_spec("egg").mesh.num_faces
    assert facts["faces"]["egg"] == facts["faces"]["egg.stl"] == faces == 1280
    assert facts["faces"]["puck"] == facts["faces"]["mesh:path=puck.stl"]


def test_table2_from_the_installed_package_equals_the_checkouts(installed, capsys):
    from jaxgrasp.cli import main

    assert main(["table2"]) == 0
    assert run(installed, "-m", "jaxgrasp", "table2") == capsys.readouterr().out


def test_fig6_default_config_from_the_installed_package(installed):
    """fig6 with its default config (fewer CM points) writes its default folder."""
    run(installed, "-m", "jaxgrasp", "fig6", "--cm-points", "3")
    folders = list((installed[1] / "runs").iterdir())
    assert len(folders) == 1 and folders[0].name.startswith("fig6-")
    assert (folders[0] / "fig6.csv").read_text().count("\n") == 1 + 4 * 3 * 2
