"""What a user installs (issue 13): every command found and documented, one `finhil` namespace,
and a wheel that runs on its own outside the clone.

- Commands are found, not listed: each module of `finhil.tools.commands` registers exactly the
  subcommand it is named for, and `finhil --help` lists them all.
- Every `finhil COMMAND` the README names answers `--help` through the installed console script
  (parsed from the README itself), and every command is named in the README.
- The wheel, built from the tracked files and installed into a fresh virtual environment, holds
  only `finhil/` (no generic `tools`, `plant`, `bus`), carries the DBC, vehicles, scenarios and
  calibration specs, and from a folder outside the clone runs `finhil run --scenario
  nominal-small` and `finhil view --help`.
"""

from __future__ import annotations

import argparse
import importlib
import json
import re
import shutil
import site
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

from finhil.tools import commands
from finhil.tools.cli import build_parser, main

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"


def _console_script() -> str:
    """The installed `finhil` entry point of this interpreter's environment."""
    here = Path(sysconfig.get_path("scripts")) / "finhil"
    found = str(here) if here.is_file() else shutil.which("finhil")
    if found is None:
        pytest.fail("the finhil console script is not installed (pip install -e '.[test]')")
    return found


def _subcommands(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(action.choices)


def readme_commands() -> set[str]:
    """The subcommands the README names as `finhil NAME` in its code (fenced blocks and inline
    code spans; prose such as "finhil is ..." is not a command)."""
    text = README.read_text(encoding="utf-8")
    fenced = re.findall(r"^```[^\n]*\n(.*?)^```", text, flags=re.S | re.M)
    inline = re.findall(r"`([^`\n]+)`", re.sub(r"^```.*?^```", "", text, flags=re.S | re.M))
    code = "\n".join(fenced + inline)
    return set(re.findall(r"(?<![\w/.-])finhil ([a-z][a-z-]*)\b", code))


def test_each_command_module_registers_its_own_command() -> None:
    """One module, one subcommand, named alike; nothing else is registered."""
    names = commands.names()
    assert {"run", "view", "design", "firmware", "sim", "console", "trim"} <= set(names)
    for name in names:
        parser = argparse.ArgumentParser()
        sub = parser.add_subparsers()
        importlib.import_module(f"finhil.tools.commands.{name}").register(sub)
        assert list(_subcommands(parser)) == [name], name
    assert sorted(_subcommands(build_parser())) == names


def test_a_new_command_module_is_found(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Dropping a module into the commands folder is all it takes (no list to forget)."""
    (tmp_path / "hello.py").write_text(
        "def register(sub):\n    sub.add_parser('hello').set_defaults(func=lambda a: 0)\n")
    monkeypatch.setattr(commands, "__path__", [*commands.__path__, str(tmp_path)])
    monkeypatch.delitem(sys.modules, "finhil.tools.commands.hello", raising=False)
    assert "hello" in commands.names()
    assert main(["hello"]) == 0
    assert "hello" in _subcommands(build_parser())


def test_readme_commands_answer_help_through_the_entry_point() -> None:
    """Every `finhil X` of the README, run as `finhil X --help` by the console script."""
    named = readme_commands()
    assert {"run", "view", "design"} <= named  # the parse finds what is obviously there
    registered = set(commands.names())
    assert named <= registered, f"the README names commands that do not exist: {named - registered}"
    assert registered <= named, f"commands the README does not name: {registered - named}"
    exe = _console_script()
    for name in sorted(named):
        r = subprocess.run([exe, name, "--help"], capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, (name, r.stderr)
        assert r.stdout.startswith(f"usage: finhil {name}"), (name, r.stdout[:200])


def test_readme_stands_alone() -> None:
    """No link or path that leaves the repository; the thesis cited instead."""
    text = README.read_text(encoding="utf-8")
    assert "../" not in text
    for target in re.findall(r"\]\(([^)]+)\)", text):
        assert "://" not in target, target
        assert (REPO / target.split("#")[0]).exists(), f"README links a missing file: {target}"
    prose = " ".join(text.split())
    assert "L. J. Dreher" in prose and "Massachusetts Institute of Technology" in prose


# ------------------------------------------------------------------------------------ wheel
def test_every_package_folder_is_in_the_wheel_list() -> None:
    """The wheel lists its packages by hand (a namespace mapped from folders): a new folder with
    an __init__.py, or a data folder, must be listed, or the wheel silently lacks it."""
    import tomllib

    cfg = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]
    mapped = {Path(v) for v in cfg["package-dir"].values()}
    assert set(cfg["packages"]) == set(cfg["package-dir"])
    folders = {p.parent.relative_to(REPO) for root in ("datafiles", "defaults", "plant", "bus",
                                                       "firmware_sim", "tools")
               for p in (REPO / root).rglob("__init__.py")}
    assert folders <= mapped, f"package folders missing from pyproject.toml: {folders - mapped}"
    data = {p.parent.relative_to(REPO) for p in REPO.glob("**/*.toml")
            if p.parts[len(REPO.parts)] in ("plant", "tools", "scenarios")}
    assert data <= mapped, f"data folders missing from pyproject.toml: {data - mapped}"


def _tracked_copy(dest: Path) -> Path:
    """The repository's tracked files (what a clone has), copied to `dest`."""
    ls = subprocess.run(["git", "ls-files", "-z"], cwd=REPO, capture_output=True, timeout=60)
    if ls.returncode != 0:
        pytest.fail(f"git ls-files failed in {REPO}: {ls.stderr.decode(errors='replace')}")
    for rel in filter(None, ls.stdout.decode().split("\0")):
        src = REPO / rel
        if src.is_file():
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / rel)
    return dest


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """finhil's wheel, built without network from a copy of the tracked files."""
    work = tmp_path_factory.mktemp("wheel")
    src = _tracked_copy(work / "src")
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                        "-q", "-w", str(work / "dist"), str(src)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    (whl,) = (work / "dist").glob("finhil-*.whl")
    return whl


def test_wheel_holds_one_namespace_and_the_data(wheel: Path) -> None:
    names = zipfile.ZipFile(wheel).namelist()
    tops = {n.split("/")[0] for n in names}
    assert tops == {"finhil", next(t for t in tops if t.endswith(".dist-info"))}, tops
    for data in ("finhil/bus/finhil.dbc", "finhil/plant/vehicles/thesis-30kt.toml",
                 "finhil/plant/vehicles/npsauv2.toml", "finhil/scenarios/appendix-c.toml",
                 "finhil/scenarios/nominal-small.toml",
                 "finhil/tools/design/calibration/thesis-30kt.toml",
                 "finhil/tools/campaign/campaigns/coefficient-tolerance.toml",
                 "finhil/tools/spec/thesis.toml",
                 "finhil/tools/commands/run.py", "finhil/tools/commands/view.py",
                 "finhil/defaults/__init__.py",
                 "finhil/tools/firmware/c/fw_app.c", "finhil/tools/firmware/c/fw_image.h",
                 "finhil/tools/firmware/c/main_m4.c", "finhil/tools/firmware/c/m4.ld"):
        assert data in names, data
    shipped = {p.name for p in (REPO / "scenarios").glob("*.toml")}
    assert shipped == {n.rsplit("/", 1)[1] for n in names if n.startswith("finhil/scenarios/")}


@pytest.fixture(scope="module")
def wheel_venv(wheel: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A fresh venv with only the wheel installed into it; the dependencies it needs are this
    environment's (a .pth line per site-packages folder: their own .pth files, such as the
    editable install's finder, are not run), so nothing is downloaded."""
    venv = tmp_path_factory.mktemp("venv") / "v"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True,
                   timeout=120)
    py = venv / "bin" / "python"
    r = subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "-q",
                        "--no-deps", str(wheel)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    purelib = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_path("
                              "'purelib'))"], capture_output=True, text=True, check=True).stdout
    deps = [p for p in {*site.getsitepackages(), sysconfig.get_path("purelib"),
                        sysconfig.get_path("platlib")} if Path(p).is_dir()]
    (Path(purelib.strip()) / "finhil-test-deps.pth").write_text("\n".join(deps) + "\n")
    return venv


def test_wheel_runs_outside_the_clone(wheel_venv: Path, tmp_path: Path) -> None:
    """From a folder outside the clone: the code comes from the venv, the generic names are not
    installed, `finhil run --scenario nominal-small` writes its folder, `finhil view --help`."""
    py, exe = wheel_venv / "bin" / "python", wheel_venv / "bin" / "finhil"
    where = subprocess.run(
        [str(py), "-c", "import json, importlib.util as u, finhil.tools.cli as c, "
         "finhil.bus.codec as k; print(json.dumps([c.__file__, str(k.DBC_PATH), "
         "[n for n in ('tools', 'plant', 'bus', 'firmware_sim') if u.find_spec(n)]]))"],
        cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert where.returncode == 0, where.stderr
    cli_file, dbc, generic = json.loads(where.stdout)
    assert Path(cli_file).is_relative_to(wheel_venv) and Path(dbc).is_relative_to(wheel_venv)
    assert Path(dbc).is_file() and generic == []
    run = subprocess.run([str(exe), "run", "--scenario", "nominal-small", "--out", "run"],
                         cwd=tmp_path, capture_output=True, text=True, timeout=900)
    assert run.returncode == 0, run.stderr
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["scenario"] == "nominal-small" and summary["firmware"]["steps"] == 2000
    for name in ("can.log", "mavlink.tlog", "telemetry.rrd"):
        assert (tmp_path / "run" / name).stat().st_size > 0, name
        assert f"run/{name}" in run.stdout
    view = subprocess.run([str(exe), "view", "--help"], cwd=tmp_path, capture_output=True,
                          text=True, timeout=120)
    assert view.returncode == 0 and view.stdout.startswith("usage: finhil view")
    # an installed finhil's shipped files are not rewritten by calibrate --write
    vehicle = next((wheel_venv / "lib").glob("python*/site-packages/finhil/plant/vehicles/"
                                             "thesis-30kt.toml"))
    before = vehicle.read_bytes()
    cal = subprocess.run([str(exe), "calibrate", "--write"], cwd=tmp_path, capture_output=True,
                         text=True, timeout=120)
    assert cal.returncode == 2 and "a file of the installed finhil" in cal.stderr, cal.stderr
    assert vehicle.read_bytes() == before
