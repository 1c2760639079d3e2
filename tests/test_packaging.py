"""Packaging: the wheel ships the packages, the scenes and resources as data, the console script,
and every built-in system under the ``lawine.systems`` entry-point group."""

import configparser
import subprocess
import sys
import tomllib
import zipfile

import pytest
from conftest import ROOT


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    out = tmp_path_factory.mktemp("wheel")
    r = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "--no-build-isolation", "-w", str(out),
         str(ROOT)],
        capture_output=True, text=True, timeout=300,
    )
    if r.returncode != 0:  # no setuptools in this environment: build in isolation (needs the package index)
        r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "-w", str(out), str(ROOT)],
                           capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    (path,) = out.glob("lawine-*.whl")
    return zipfile.ZipFile(path)


def test_wheel_has_packages_scenes_and_resources(wheel):
    names = set(wheel.namelist())
    for pkg in ("engine", "systems", "components"):
        assert f"{pkg}/__init__.py" in names, pkg
    shipped_scenes = {n.rsplit("/", 1)[1] for n in names if "/data/share/lawine/scenes/" in n}
    assert shipped_scenes == {p.name for p in (ROOT / "scenes").glob("*.toml")}
    shipped_resources = {n.rsplit("/", 1)[1] for n in names if "/data/share/lawine/resources/" in n}
    assert shipped_resources == {p.name for p in (ROOT / "resources").iterdir() if p.is_file()}


def test_wheel_registers_console_script_and_every_builtin_system(wheel):
    (ep_name,) = [n for n in wheel.namelist() if n.endswith(".dist-info/entry_points.txt")]
    eps = configparser.ConfigParser()
    eps.read_string(wheel.read(ep_name).decode())
    assert eps["console_scripts"]["lawine"] == "engine.cli:main"
    declared = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["entry-points"]["lawine.systems"]
    assert dict(eps["lawine.systems"]) == declared
    # every built-in system module exists in the wheel
    names = set(wheel.namelist())
    for target in declared.values():
        module = target.split(":")[0]
        assert module.replace(".", "/") + ".py" in names or module.replace(".", "/") + "/__init__.py" in names, target


@pytest.mark.parametrize("layout", ["prefix", "user"])
def test_an_installed_package_finds_the_data_beside_its_install(tmp_path, monkeypatch, layout):
    """A wheel puts the scenes and resources in <base>/share/lawine and the packages in
    <base>/lib/pythonX.Y/site-packages; with ``pip install --user`` the base is the user's
    (~/.local), which is neither sys.prefix nor the running scheme's data folder."""
    import importlib.util
    import shutil

    base = tmp_path / ("home/.local" if layout == "user" else "env")
    package = base / "lib" / f"python{sys.version_info[0]}.{sys.version_info[1]}" / "site-packages" / "engine"
    package.mkdir(parents=True)
    shutil.copy(ROOT / "engine" / "data.py", package / "data.py")
    (base / "share" / "lawine" / "scenes").mkdir(parents=True)
    # another install's (older) data where the running scheme points: never picked over the package's own
    other = tmp_path / "usr" / "local"
    (other / "share" / "lawine" / "scenes").mkdir(parents=True)
    import sysconfig

    real = sysconfig.get_path
    monkeypatch.setattr(sysconfig, "get_path",
                        lambda name, *a, **k: str(other) if name == "data" else real(name, *a, **k))
    spec = importlib.util.spec_from_file_location("installed_data", package / "data.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert module.data_root() == base / "share" / "lawine"
    assert module.default_scene() == base / "share" / "lawine" / "scenes" / "avalanche.toml"
