"""The core reads as the paper: five files (and what they import) that hold the paper alone,
each opening with its section, banners in the paper's order, one home per equation; the
extensions are layers that the core never imports or names."""
import ast
import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CORE = ("torcs_env.py", "reward.py", "ddpg.py", "train.py", "plot.py")
THIRD_PARTY = {"numpy", "torch", "gymnasium", "matplotlib", "PIL"}
LAYER_WORDS = re.compile(r"traffic|blind|headway|contact cost|sectors?[- ]only|learn sectors|"
                         r"stable.baselines|\bSB3\b", re.I)
# A section of the paper as a sortable number: §3.2 -> 3.2; the figures by their number
SECTION = re.compile(r"§(\d)\.(\d)")
FIGURE = re.compile(r"Figure (\d)")
BANNER = re.compile(r"^# ?-{3,} (.*?) -+$")
EQ_TAG = re.compile(r"#\s*eqs?\. (\d+)(?:-(\d+))?")      # a comment that starts with its equation


def source(name):
    return (ROOT / name).read_text()


def top_level_imports(tree):
    """The modules a file imports (the top name of each), wherever the import stands."""
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0:
            names.add(node.module.split(".")[0])
    return names


def core_closure():
    """The core files and every project file they import."""
    project = {p.stem for p in ROOT.glob("*.py")}
    seen, todo = set(), [Path(n).stem for n in CORE]
    while todo:
        name = todo.pop()
        if name not in seen:
            seen.add(name)
            todo += [m for m in top_level_imports(ast.parse(source(f"{name}.py"))) if m in project]
    return sorted(f"{n}.py" for n in seen)


def test_the_core_imports_only_itself_and_its_libraries():
    allowed = {Path(n).stem for n in CORE} | THIRD_PARTY | set(sys.stdlib_module_names)
    for name in CORE:
        imported = top_level_imports(ast.parse(source(name)))
        assert imported <= allowed, f"{name} imports {sorted(imported - allowed)}"
    assert core_closure() == sorted(CORE)


def test_the_core_is_within_its_line_budget():
    lines = {name: len(source(name).splitlines()) for name in core_closure()}
    assert sum(lines.values()) <= 2300, lines
    assert max(lines.values()) <= 1300, lines


@pytest.mark.parametrize("name", CORE)
def test_the_core_never_speaks_of_its_layers(name):
    found = [(i, line.strip()) for i, line in enumerate(source(name).splitlines(), 1)
             if LAYER_WORDS.search(line)]
    assert not found, f"{name}: {found}"


@pytest.mark.parametrize("name", CORE)
def test_each_core_file_opens_with_its_section(name):
    doc = ast.get_docstring(ast.parse(source(name)))
    assert doc and SECTION.search(doc.split("\n\n")[0]), f"{name}: no § in its opening"


@pytest.mark.parametrize("name", CORE)
def test_banners_come_in_the_papers_order(name):
    banners = [m.group(1) for line in source(name).splitlines() if (m := BANNER.match(line))]
    for pattern in (SECTION, FIGURE):
        order = [tuple(map(int, p.groups())) for b in banners if (p := pattern.search(b))]
        assert order == sorted(order), f"{name}: banners out of the paper's order: {banners}"


def equation_homes():
    """{equation: [(file, line)]}: code lines whose comment starts with it ("# eq. 5",
    "# eqs. 3-4" for both)."""
    homes = {n: [] for n in range(1, 11)}
    for name in CORE:
        for i, line in enumerate(source(name).splitlines(), 1):
            code, _, comment = line.partition("#")
            m = EQ_TAG.match("#" + comment)
            if code.strip() and comment and m:
                last = int(m.group(2) or m.group(1))
                for n in range(int(m.group(1)), last + 1):
                    homes[n].append((name, i))
    return homes


def test_each_equation_has_one_home_in_code():
    homes = equation_homes()
    assert homes.pop(2) == []                 # eq. 2 is DPG's stochastic gradient: no code
    assert {n: len(h) for n, h in homes.items()} == {n: 1 for n in homes}, homes
    why = [line for line in source("ddpg.py").splitlines() if "eq. 2" in line]
    assert why and "no counterpart" in " ".join(why)
    readme = (ROOT / "README.md").read_text()
    assert re.search(r"eq\. 2[^\n|]*\|[^\n]*no code", readme), "the README says eq. 2 has no code"


def test_layers_use_the_core_through_public_names():
    """A layer imports no private (_underscored) name of a core module."""
    layers = [p for p in ROOT.glob("*.py") if p.name not in CORE] + list(ROOT.glob("benchmarks/*.py"))
    core = {Path(n).stem for n in CORE}
    for path in layers:
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module in core:
                private = [a.name for a in node.names if a.name.startswith("_")]
                assert not private, f"{path.name} imports {private} from {node.module}"


def test_the_readme_stays_within_25000_characters():
    assert len((ROOT / "README.md").read_bytes()) <= 25_000       # as bytes: the stricter
