"""The documentation against the code: ``docs/metrics.md`` documents every key the runs write and
only keys they write; no tracked file points outside the repository."""

import importlib
import json
import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
METRICS_DOC = ROOT / "docs" / "metrics.md"
KEY_HEADER = ["key", "unit", "meaning", "written by"]

# the values of each placeholder of docs/metrics.md (its "Placeholders" table names the same ones)
PLACEHOLDERS = {
    "<r>": r"[1-9][0-9]*",
    "<k>": r"1|2",
    "<class>": r"tracking|encounter",
    "<split>": r"env|trajectory",
    "<decision>": (
        r"gpc_var_exact|gpc_var_float32|gpc_var_lowrank|gpc_f32mean|gpc_barrier|numpy|numpy_var_exact|mpc_iters3"
    ),
}

# Documented keys that no smoke-sized run of the tests writes: the default run's choices on validation
# environments (gpc.dagger_select=validation and six gains; experiment=smoke has last and [1.0]), the
# closed-loop refinement (experiment=smoke has none), and the validation set built for the gain or the
# refinement when DAgger's model comes from the cache. They are checked in the
# package's source instead (test_keys_only_the_default_run_writes_are_in_the_source).
DEFAULT_ONLY = {
    "gp.dagger_val_collisions",
    "gp.dagger_val_cost_ratio_median",
    "gp.dagger_selected",
    "gp.gain",
    "gp.gain_val_collisions",
    "gp.gain_val_cost_ratio_median",
    "stages.<split>/dagger/validation",
    "stages.<split>/dagger/validation/validation_set",
    "stages.<split>/gain",
    "stages.<split>/gain/validation_set",
    "gp.refine_round",
    "gp.refine_val_collisions",
    "gp.refine_val_cost_ratio_median",
    "stages.<split>/refine",
    "stages.<split>/refine/validation_set",
}


def cells(line: str) -> list[str]:
    """The cells of a markdown table row (``\\|`` is a bar inside a cell)."""
    return [c.strip() for c in re.split(r"(?<!\\)\|", line.strip())[1:-1]]


def key_tables() -> list[tuple[tuple[str, ...], str, list[str]]]:
    """Every row of docs/metrics.md's key tables (header :data:`KEY_HEADER`) as ``(containers, key,
    cells)``: ``containers`` the backticked names in the heading above the table (sections such as
    ``gp``, nested objects such as ``table3.seen``, lists of objects such as ``s5.rows[]``), ``key``
    the backticked name in the row's first cell."""
    rows, heading, in_table = [], (), False
    for line in METRICS_DOC.read_text().splitlines():
        if line.startswith("#"):
            heading, in_table = tuple(re.findall(r"`([^`]+)`", line)), False
        elif line.startswith("|"):
            c = cells(line)
            if c == KEY_HEADER:
                assert heading, f"a key table without a section heading: {line}"
                in_table = True
            elif in_table and not re.fullmatch(r"[-: ]+", c[0]):
                m = re.fullmatch(r"`([^`]+)`", c[0])
                assert m and len(c) == len(KEY_HEADER) and all(c), f"docs/metrics.md: a bad key row: {line}"
                rows.append((heading, m.group(1), c))
        else:
            in_table = False
    return rows


def pattern(name: str) -> re.Pattern:
    """``name`` with its placeholders (:data:`PLACEHOLDERS`) as a regular expression."""
    parts = re.split(r"(<[a-z]+>)", name)
    for p in parts[1::2]:
        assert p in PLACEHOLDERS, f"docs/metrics.md: placeholder {p} in {name!r} has no values in PLACEHOLDERS"
    return re.compile("".join(f"(?:{PLACEHOLDERS[p]})" if i % 2 else re.escape(p) for i, p in enumerate(parts)))


def documented() -> list[tuple[str, list[re.Pattern], re.Pattern]]:
    """``(name, container patterns, key pattern)`` of every documented key; name: ``<first container>.<key>``."""
    return [(f"{cs[0]}.{k}", [pattern(c) for c in cs], pattern(k)) for cs, k, _ in key_tables()]


def written(run_dirs) -> set[tuple[str, str]]:
    """``(container, key)`` of every value in the runs' ``metrics.json``: a nested object's keys under
    ``section.key``, the objects of a list of objects under ``section.key[]``."""
    out: set[tuple[str, str]] = set()

    def walk(container: str, obj: dict) -> None:
        for k, v in obj.items():
            if isinstance(v, dict):
                walk(f"{container}.{k}", v)
            elif isinstance(v, list) and v and all(isinstance(i, dict) for i in v):
                for i in v:
                    walk(f"{container}.{k}[]", i)
            else:
                out.add((container, k))

    for d in run_dirs:
        for section, values in json.loads((Path(d) / "metrics.json").read_text()).items():
            walk(section, values)
    return out


def matches(doc_entry, container: str, key: str) -> bool:
    _, containers, k = doc_entry
    return bool(k.fullmatch(key)) and any(c.fullmatch(container) for c in containers)


def undocumented(run_dirs) -> list[str]:
    doc = documented()
    return sorted(f"{c}.{k}" for c, k in written(run_dirs) if not any(matches(d, c, k) for d in doc))


def test_metrics_doc_parses_and_names_functions_that_exist():
    rows = key_tables()
    assert len(rows) > 150
    names = [f"{cs[0]}.{k}" for cs, k, _ in rows]
    assert len(names) == len(set(names)), "a key documented twice in one table"
    # the placeholders: the doc's table lists exactly those the test gives values
    text = METRICS_DOC.read_text()
    table = text[text.index("## Placeholders") :].split("\n## ")[0]
    listed = {m.group(1) for line in table.splitlines() if (m := re.match(r"\| `(<[a-z]+>)` \|", line))}
    assert listed == set(PLACEHOLDERS)
    # every function named as a writer exists (module relative to gpcjax.experiments, else to gpcjax)
    for cs, k, c in rows:
        writers = c[3].split(" with ")[0].split(" when ")[0]
        funcs = re.findall(r"`([a-z_]+)\.([a-z_0-9]+)`", writers)
        assert funcs, f"{cs[0]}.{k}: no writing function named"
        for mod, attr in funcs:
            try:
                module = importlib.import_module(f"gpcjax.experiments.{mod}")
            except ModuleNotFoundError:
                module = importlib.import_module(f"gpcjax.{mod}")
            assert callable(getattr(module, attr, None)), f"{cs[0]}.{k}: {mod}.{attr} does not exist"


@pytest.mark.slow
def test_every_key_a_smoke_run_writes_is_documented(smoke_run):
    missing = undocumented([smoke_run])
    assert not missing, f"written by experiment=smoke, not in docs/metrics.md: {missing}"


@pytest.mark.slow
def test_every_key_the_paper_experiments_write_is_documented(experiment_runs):
    missing = undocumented(experiment_runs.values())
    assert not missing, f"written by the paper experiments, not in docs/metrics.md: {missing}"


@pytest.mark.slow
def test_every_documented_key_is_written(smoke_run, experiment_runs):
    keys = written([smoke_run, *experiment_runs.values()])
    unwritten, also_written = [], []
    for entry in documented():
        hit = any(matches(entry, c, k) for c, k in keys)
        if hit and entry[0] in DEFAULT_ONLY:
            also_written.append(entry[0])
        elif not hit and entry[0] not in DEFAULT_ONLY:
            unwritten.append(entry[0])
    assert not unwritten, f"in docs/metrics.md, written by no run: {unwritten}"
    assert not also_written, f"written by a smoke-sized run: take them out of DEFAULT_ONLY: {also_written}"


def test_keys_only_the_default_run_writes_are_in_the_source():
    """The documented keys of :data:`DEFAULT_ONLY` are written by the package: a stage's every part is a
    ``stage("...")`` of the source; a key's name is a string literal there, or, for a pattern, every
    literal piece of it is in the source."""
    names = {e[0] for e in documented()}
    assert DEFAULT_ONLY <= names, f"not in docs/metrics.md: {sorted(DEFAULT_ONLY - names)}"
    source = "\n".join(p.read_text() for p in sorted((ROOT / "gpcjax").rglob("*.py")))
    for name in sorted(DEFAULT_ONLY):
        section, key = name.split(".", 1)
        if section == "stages":
            for part in key.split("/"):
                assert part in PLACEHOLDERS or f'stage("{part}")' in source, (name, part)
        elif not re.search(r"<[a-z]+>", key):
            assert f'"{key}"' in source or f"'{key}'" in source, name
        else:
            for piece in re.split(r"<[a-z]+>", key):
                assert piece in source, (name, piece)


def test_no_tracked_file_points_outside_the_repository():
    """``..`` + ``/shared``: the developers' notes beside the clone, which a clone does not have."""
    needle = "/".join(["..", "shared"]).encode()
    res = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True)
    if res.returncode != 0:
        pytest.skip("not a git checkout")
    files = [ROOT / f for f in res.stdout.decode().split("\0") if f]
    bad = [str(p.relative_to(ROOT)) for p in files if p.is_file() and needle in p.read_bytes()]
    assert not bad, f"tracked files that point outside the repository: {bad}"
