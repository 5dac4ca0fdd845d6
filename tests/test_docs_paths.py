"""Every repository path docs/architecture.md and the README name exists: in backticks or in a
code block (the data-flow diagram), a folder, a file, a module (`session/live_faults`) or a
module with the name after its dot (`bus/codec.SignalLayout`), from the repository's root or
from `tools/` (`design/controllers.py`); in a table row of a folder, a file it names bare
(`image.py`, `thesis.toml`) is in that folder or below it. So a map never points at a file that
moved or was renamed."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

from finhil.tools.telemetry import blueprint

ROOT = Path(__file__).resolve().parent.parent
DOCS = ("docs/architecture.md", "README.md")
DIAGRAMS = ("docs/architecture.md",)  # whose code blocks name modules (the data flow)
_TICKED = re.compile(r"`([^`\s]+)`")
_FENCED = re.compile(r"^```[^\n]*\n(.*?)^```", re.S | re.M)
_BARE_FILE = re.compile(r"[\w\-]+(\.[\w\-]+)*\.(py|toml|c|h|dbc|ld|json|sh)")
_PATHLIKE = re.compile(r"[A-Za-z_][\w.\-]*(/[\w.\-]+)*/?")
# folders a command writes, which the README names beside the files in them, not the repository's
WRITTEN = {"run/", "plots/"}
# entity paths of the rerun recording (a recording's, not files): the blueprint's own constants
RECORDED = {v for k, v in vars(blueprint).items()
            if k.isupper() and isinstance(v, str) and "/" in v}


def named_paths(text: str, words: list[str] | None = None) -> list[str]:
    """The backticked words (or `words`) that read as repository paths: a slash inside, no
    scheme, no placeholder folder (`DIR/...`, `OUT/...`) and no absolute path."""
    out = []
    for word in _TICKED.findall(text) if words is None else words:
        word = word.split("::", 1)[0]
        if "/" not in word or not _PATHLIKE.fullmatch(word):
            continue
        head = word.split("/", 1)[0]
        if head.isupper() or head in ("", "tmp") or word in WRITTEN | RECORDED:
            continue
        out.append(word)
    return out


def defines(module: Path, name: str) -> bool:
    """Whether a module defines (or imports) `name` at its top level."""
    tree = ast.parse(module.read_text(encoding="utf-8"))
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            found = {node.name}
        elif isinstance(node, (ast.Assign, ast.AnnAssign)):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            found = {n.id for tg in targets for n in ast.walk(tg) if isinstance(n, ast.Name)}
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            found = {(a.asname or a.name).split(".")[0] for a in node.names}
        else:
            continue
        if name in found:
            return True
    return False


def exists(word: str, row: str = "") -> bool:
    """A folder or file at `word` (from the root, tools/ or the folder of the table's `row`),
    a module (`session/live_faults`), or `path/module.Name`'s module defining Name."""
    folder, _, last = word.rstrip("/").rpartition("/")
    parts = last.split(".")
    bases = (ROOT, ROOT / "tools", ROOT / row)
    if any((base / folder / n).exists() for base in bases for n in (last, f"{last}.py")):
        return True
    for i in range(1, len(parts)):
        for base in bases:
            module = base / folder / (".".join(parts[:i]) + ".py")
            if module.is_file() and defines(module, parts[i]):
                return True
    return False


def diagram_paths(text: str) -> list[str]:
    """The paths named without backticks in the code blocks (`plant/node.PlantNode`)."""
    words = []
    for block in _FENCED.findall(text):
        words += re.findall(r"[A-Za-z_][\w.\-]*(?:/[\w.\-]+)+/?", block)
    return named_paths("", words)


def in_folder(name: str, row: str) -> bool:
    """A file named bare in a folder's table row: in that folder or below it."""
    base = ROOT / row
    return (base / name).exists() or any(base.rglob(name))


def missing_in(text: str, diagrams: bool = True) -> list[str]:
    """The paths `text` names that do not exist; in a table row whose first cell is a folder
    (a first cell `tools/firmware/`), a path may be relative to it (`c/`), and a file named
    bare (`codegen.py`) must be in it. `diagrams`: the code blocks too (a map's; the README's
    are command lines and their output, whose paths are the run's)."""
    out = [w for w in diagram_paths(text) if not exists(w)] if diagrams else []
    for line in text.splitlines():
        first = _TICKED.match(line.removeprefix("| "))
        row = first.group(1) if line.startswith("| `") and first and first.group(1).endswith(
            "/") else ""
        out += [w for w in named_paths(line) if not exists(w, row)]
        if row:
            out += [f"{row}{w}" for w in _TICKED.findall(line)
                    if "/" not in w and _BARE_FILE.fullmatch(w) and not in_folder(w, row)]
    return sorted(set(out))


@pytest.mark.parametrize("doc", DOCS)
def test_every_path_a_document_names_exists(doc: str) -> None:
    text = (ROOT / doc).read_text(encoding="utf-8")
    assert len(named_paths(text)) > 5, f"{doc} names hardly a path: the pattern is wrong"
    missing = missing_in(text, diagrams=doc in DIAGRAMS)
    assert not missing, f"{doc} names paths that do not exist: {', '.join(missing)}"


def test_a_moved_file_is_found_missing() -> None:
    """The check itself: a path that is not there, and a module's attribute that is."""
    assert named_paths("see `plant/nowhere.py` and `DIR/summary.json`") == ["plant/nowhere.py"]
    assert not exists("plant/nowhere.py")
    assert exists("bus/codec.SignalLayout") and exists("design/controllers.py")
    assert not exists("bus/nocodec.SignalLayout")
    assert missing_in("| `tools/firmware/` | x | `c/`, `d/` |") == ["d/"]
    # a file named bare in its folder's row, found below it; a renamed one is not
    assert missing_in("| `tools/firmware/` | x | `codegen.py`, `fw_app.c`, `gone.py` |") == [
        "tools/firmware/gone.py"]
    assert missing_in("| `firmware_sim/` | x | `commands.py` |") == [
        "firmware_sim/commands.py"]
    # the diagram's paths, without backticks: a module, a module's name, a moved one
    diagram = ("```\n  session/live_faults ... plant/node.PlantNode\n"
               "  console/station.ScenarioPlayer\n")
    assert missing_in(diagram + "  DIR/can.log\n```\n") == ["console/station.ScenarioPlayer"]
    assert not exists("bus/codec.NoSuchLayout")  # a module that does not define the name
