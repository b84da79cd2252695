"""Mutation testing of the core formula modules (issue 11). Not run in CI.

Usage (from the repository root, with the project's virtualenv):

    .venv/bin/pip install mutmut                       # once; mutmut 3.8 is what this was written against
    .venv/bin/python benchmarks/mutation.py --list     # the modules and the tests each one runs
    .venv/bin/python benchmarks/mutation.py --module px4
    .venv/bin/python benchmarks/mutation.py --module protocol --tests "tests/test_protocol.py -k round_trip"
    .venv/bin/python benchmarks/mutation.py            # every module, one after another
    .venv/bin/python benchmarks/mutation.py --tree /tmp/before --out /tmp/before.json   # another checkout

Options: --module NAME (repeatable; names from --list, `systems/tlc` style paths work too), --tests "pytest
args" (replaces the module's default selection; only with one --module), --tree DIR (the checkout to test,
default this repository), --workers N (parallel mutants, default 1: the machine is shared), --out FILE
(JSON results, default mutation-results.json in the run's temp directory), --keep (keep the temp copies),
--all-tests (every mutant runs the whole selection, see LAUNCHER below; slower, but sees what module-scoped
fixtures compute),
--timeout-multiplier / --timeout-constant (mutmut's timeout: (test time + constant) * multiplier seconds
of wall time per mutant).

What it does, per module: copies the tree's files (`git ls-files -co --exclude-standard`, so uncommitted
edits are included and nothing is written to the tree) to a temp directory, writes a [tool.mutmut] section
into the copy's pyproject.toml, and runs `mutmut run` there. mutmut 3 rewrites every function of the module
into a trampoline holding all its mutants, records which selected tests call which function, then forks one
child per mutant that runs only those tests (with -x) and selects the mutant by an environment variable, so
pydrake, numpy and casadi are imported once per module, not once per mutant. Children fork from a server
process that has collected the selected tests (so pydrake and the test modules are imported) but has not run
any (process_isolation = forkserver, forkserver_warmup = collect), so no state left by the clean run (caches,
module globals) leaks into a mutant's run.

Output: per module, the score (killed / total; a timeout counts as killed, "no tests" counts as survived:
no selected test calls that function), then each surviving mutant as file:line and its diff; all of it also
in the JSON file. Limits of the tool, which bound what a score means: mutmut mutates only code inside
functions and methods (not module-level constants or class attributes) and skips decorated functions other
than @staticmethod/@classmethod, so those lines are never counted.
"""

from __future__ import annotations

import argparse
import ast
import json
import os
import re
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

# Every package the tests import must be inside mutmut's copy: mutmut removes the tree from sys.path, and a
# package left out would be imported from the editable install (the main checkout), not from the copy.
SOURCE_PACKAGES = ["ava_drake", "mpc", "hardware_interface", "diagrams"]

NOT_SLOW = ["-m", "not slow"]

# module name -> (source file, default pytest selection: that module's own fast tests)
MODULES: dict[str, tuple[str, list[str]]] = {
    "eom": ("ava_drake/eom.py", ["tests/test_rotations_eom.py", "tests/test_kernels.py", *NOT_SLOW]),
    "rotations": ("ava_drake/rotations.py", ["tests/test_rotations_eom.py", "tests/test_kernels.py", *NOT_SLOW]),
    "tlc": ("ava_drake/systems/tlc.py", ["tests/test_tlc.py", *NOT_SLOW]),
    "allocator": (
        "ava_drake/systems/allocator.py",
        ["tests/test_allocation.py", "-k", "not aggressive and not losing and not three", *NOT_SLOW],
    ),
    "px4": ("ava_drake/systems/px4.py", ["tests/test_px4.py", *NOT_SLOW]),
    "mixer": ("ava_drake/mixer.py", ["tests/test_motors.py", "tests/test_px4.py", *NOT_SLOW]),
    "motors": ("ava_drake/systems/motors.py", ["tests/test_motors.py", *NOT_SLOW]),
    # the 1e5-frame fuzz (8 s a run) and the throughput test (a timed bound) would make every mutant slow
    "protocol": (
        "hardware_interface/codec.py",
        ["tests/test_protocol.py", "-k", "not 1e5 and not are_fast", *NOT_SLOW],
    ),
    # "model" alone would also select test_mpc_is_competent_on_the_nominal_model (50 s of closed loop)
    "mpc_model": (
        "mpc/model.py",
        ["tests/test_mpc.py", "-k", "model_step or jacobian or config or terminal", *NOT_SLOW],
    ),
}
ALIASES = {Path(src).with_suffix("").as_posix(): name for name, (src, _) in MODULES.items()}
ALIASES.update({Path(src).with_suffix("").as_posix().split("/", 1)[1]: name for name, (src, _) in MODULES.items()})

# mutmut 3.8's mutmut.stats.status_by_exit_code (importing mutmut needs its config in the cwd, so copied here).
STATUS_BY_EXIT_CODE: dict[int | None, str] = {
    1: "killed",
    3: "killed",
    0: "survived",
    5: "no tests",
    2: "interrupted",
    None: "not checked",
    33: "no tests",
    34: "skipped",
    35: "suspicious",
    36: "timeout",
    37: "caught by type check",
    -24: "timeout",
    24: "timeout",
    152: "timeout",
    255: "timeout",
    -11: "segfault",
    -9: "segfault",
}
DETECTED = {"killed", "timeout", "segfault", "caught by type check"}


@dataclass
class Survivor:
    name: str
    status: str
    location: str
    diff: str


@dataclass
class ModuleResult:
    module: str
    source: str
    tests: list[str]
    all_tests: bool = False
    total: int = 0
    killed: int = 0
    timeout: int = 0
    survived: int = 0
    no_tests: int = 0
    other: int = 0
    score: float = 0.0
    wall_s: float = 0.0
    error: str = ""
    note: str = ""
    survivors: list[Survivor] = field(default_factory=list)


def resolve_module(name: str) -> str:
    key = name.removesuffix(".py").strip("/")
    if key in MODULES:
        return key
    if key in ALIASES:
        return ALIASES[key]
    raise SystemExit(f"unknown module {name!r}; choose from {', '.join(MODULES)}")


def copy_tree(tree: Path, dest: Path) -> None:
    """Copy the tree's tracked and untracked-but-not-ignored files (its working-tree state) to dest."""
    out = subprocess.run(
        ["git", "-C", str(tree), "ls-files", "-co", "--exclude-standard", "-z"],
        check=True,
        capture_output=True,
    ).stdout.decode()
    for rel in filter(None, out.split("\0")):
        src = tree / rel
        if rel.startswith("mutants/") or not src.is_file():  # deleted in the working tree, or a submodule
            continue
        target = dest / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(src, target)


def toml_list(items: list[str]) -> str:
    return "[" + ", ".join(json.dumps(s) for s in items) + "]"


def write_config(copy: Path, source: str, tests: list[str], timeout_multiplier: float, timeout_constant: float) -> None:
    """Append [tool.mutmut] to the copy's pyproject.toml (the tree's own file is never touched)."""
    pyproject = copy / "pyproject.toml"
    text = pyproject.read_text()
    if "[tool.mutmut]" in text:
        text = text[: text.index("[tool.mutmut]")]
    also_copy = sorted(p.name for p in copy.iterdir() if p.name not in SOURCE_PACKAGES and p.name != "pyproject.toml")
    text += f"""
[tool.mutmut]
source_paths = {toml_list(SOURCE_PACKAGES)}
only_mutate = {toml_list([source])}
also_copy = {toml_list(also_copy)}
pytest_add_cli_args = ["-p", "no:randomly", "-p", "no:cacheprovider", "-W", "ignore::DeprecationWarning"]
pytest_add_cli_args_test_selection = {toml_list(tests)}
process_isolation = "forkserver"
forkserver_warmup = "collect"
timeout_multiplier = {timeout_multiplier}
timeout_constant = {timeout_constant}
use_git_change_detection = false
track_dependencies = false
"""
    pyproject.write_text(text)


def function_lines(source_file: Path) -> dict[str, int]:
    """First line (its first decorator, else its `def`) of each function in the file, keyed by mutmut's mangled
    name (x_func, xǁClassǁmethod); mutmut's diff of a mutant is of that function's text from that line on."""
    lines: dict[str, int] = {}

    def first_line(node: ast.FunctionDef | ast.AsyncFunctionDef) -> int:
        return min([node.lineno, *(d.lineno for d in node.decorator_list)])

    for node in ast.parse(source_file.read_text()).body:
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            lines[f"x_{node.name}"] = first_line(node)
        elif isinstance(node, ast.ClassDef):
            for item in node.body:
                if isinstance(item, ast.FunctionDef | ast.AsyncFunctionDef):
                    lines[f"x\u01c1{node.name}\u01c1{item.name}"] = first_line(item)
    return lines


def mutant_location(source: str, name: str, diff: str, def_lines: dict[str, int]) -> str:
    """file:line of the first changed line of a mutant, from the diff of its function's text."""
    start = def_lines.get(name.rsplit(".", 1)[-1].split("__mutmut_")[0])
    if start is None:
        return f"{source}:?"
    orig_line = None
    for line in diff.splitlines():
        m = re.match(r"@@ -(\d+)", line)
        if m:
            orig_line = int(m.group(1)) - 1
        elif orig_line is not None and not line.startswith("+"):
            orig_line += 1
            if line.startswith("-"):
                return f"{source}:{start + orig_line - 1}"
    return f"{source}:{start}"


# Runs `mutmut run`; with "all" first, every mutant runs the whole selection instead of only the tests that
# called its function in the clean run. mutmut charges a function to the test during which it ran, so a function
# called only from a module-scoped fixture is charged to the first test using the fixture, and the later tests
# that assert on the fixture's result never see its mutants.
LAUNCHER = """
import sys
from collections import defaultdict

import mutmut.__main__ as mm
from mutmut.state import state

if sys.argv.pop(1) == "all":

    class _EveryTest(defaultdict):
        def __init__(self, keys, tests):
            super().__init__(set)
            self.every = tests
            for k in keys:
                self[k] = set(tests)

        def get(self, key, default=None):
            return set(self.every)

        def __missing__(self, key):
            return set(self.every)

    _collect = mm.collect_or_load_stats

    def _collect_then_widen(*args, **kwargs):
        _collect(*args, **kwargs)
        st = state()
        keys = list(st.tests_by_mangled_function_name)
        st.tests_by_mangled_function_name = _EveryTest(keys, set(st.duration_by_test))

    mm.collect_or_load_stats = _collect_then_widen
sys.argv[0] = "mutmut"
mm.cli()
"""

DIFF_DUMPER = """
import json, sys
from mutmut.mutation.diff_apply import get_diff_for_mutant
out = {}
for name in json.loads(sys.argv[1]):
    try:
        out[name] = get_diff_for_mutant(name, path=sys.argv[2])
    except Exception as e:  # report it, do not stop the others
        out[name] = f"(no diff: {e!r})"
print(json.dumps(out))
"""


def run_module(
    name: str,
    tree: Path,
    tests: list[str] | None,
    workers: int,
    base: Path,
    keep: bool,
    timeout_multiplier: float,
    timeout_constant: float,
    all_tests: bool = False,
) -> ModuleResult:
    source, default_tests = MODULES[name]
    tests = tests or default_tests
    result = ModuleResult(module=name, source=source, tests=tests, all_tests=all_tests)
    workdir = base / name
    copy = workdir / "tree"
    t0 = time.monotonic()
    try:
        copy_tree(tree, copy)
        if not (copy / source).is_file():
            result.error = f"{source} does not exist in {tree}"
            return result
        missing = [t.split("::")[0] for t in tests if t.startswith("tests/") and not (copy / t.split("::")[0]).exists()]
        if missing:
            result.error = f"test file(s) missing in {tree}: {', '.join(missing)}"
            return result
        write_config(copy, source, tests, timeout_multiplier, timeout_constant)
        env = dict(os.environ, MPLBACKEND="Agg", PYTHONDONTWRITEBYTECODE="1")
        log = workdir / "mutmut.log"
        print(f"[{name}] mutmut run in {copy} (log {log}); tests: {shlex.join(tests)}", flush=True)
        with log.open("w") as fh:
            proc = subprocess.run(
                [sys.executable, "-c", LAUNCHER, "all" if all_tests else "own", "run", "--max-children", str(workers)],
                cwd=copy,
                env=env,
                stdout=fh,
                stderr=subprocess.STDOUT,
            )
        meta_path = copy / "mutants" / (source + ".meta")
        if not meta_path.exists():
            tail = log.read_text()[-2000:]
            result.error = f"mutmut exited {proc.returncode} without results; log tail:\n{tail}"
            return result
        codes: dict[str, int | None] = json.loads(meta_path.read_text())["exit_code_by_key"]
        statuses = {k: STATUS_BY_EXIT_CODE.get(v, "suspicious") for k, v in codes.items()}
        uncovered = "could not find any test case for any mutant" in log.read_text()
        if uncovered:  # mutmut stops before running any mutant: the selection calls no function of the module
            statuses = {k: "no tests" for k in statuses}
            result.note = "no selected test calls any function of the module: every mutant survives"
        result.total = len(statuses)
        result.killed = sum(s in DETECTED - {"timeout"} for s in statuses.values())
        result.timeout = sum(s == "timeout" for s in statuses.values())
        result.survived = sum(s == "survived" for s in statuses.values())
        result.no_tests = sum(s == "no tests" for s in statuses.values())
        result.other = result.total - result.killed - result.timeout - result.survived - result.no_tests
        result.score = (result.killed + result.timeout) / result.total if result.total else 0.0
        if proc.returncode != 0 and not uncovered:
            result.error = f"mutmut exited {proc.returncode} (see {log})"
        undetected = sorted((k for k, s in statuses.items() if s not in DETECTED), key=mutant_sort_key)
        if undetected:
            dumped = subprocess.run(
                [sys.executable, "-c", DIFF_DUMPER, json.dumps(undetected), source],
                cwd=copy,
                env=env,
                capture_output=True,
                text=True,
            )
            diffs = json.loads(dumped.stdout) if dumped.returncode == 0 else {}
            def_lines = function_lines(copy / source)
            for k in undetected:
                diff = diffs.get(k, "(no diff)")
                result.survivors.append(Survivor(k, statuses[k], mutant_location(source, k, diff, def_lines), diff))
        return result
    finally:
        result.wall_s = round(time.monotonic() - t0, 1)
        if not keep:
            shutil.rmtree(workdir / "tree", ignore_errors=True)


def mutant_sort_key(name: str) -> tuple[str, int]:
    func, _, num = name.rpartition("__mutmut_")
    return func, int(num) if num.isdigit() else 0


def print_result(r: ModuleResult) -> None:
    print(f"\n=== {r.module} ({r.source}) — tests: {shlex.join(r.tests)}")
    if r.error:
        print(f"    ERROR: {r.error}")
    if r.note:
        print(f"    note: {r.note}")
    if r.total:
        print(
            f"    score {r.killed + r.timeout}/{r.total} = {100 * r.score:.1f} %  (killed {r.killed}, timeout "
            f"{r.timeout}, survived {r.survived}, no tests {r.no_tests}, other {r.other}); {r.wall_s:.0f} s"
        )
    for s in r.survivors:
        print(f"\n--- {s.location}  {s.name}  [{s.status}]")
        print("\n".join(line for line in s.diff.splitlines() if not line.startswith(("---", "+++"))))


def print_table(results: list[ModuleResult]) -> None:
    print("\n| module | mutants | killed | timeout | survived | no tests | score | wall |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for r in results:
        score = f"{100 * r.score:.1f} %" if r.total else "—"
        print(
            f"| {r.module} | {r.total} | {r.killed} | {r.timeout} | {r.survived} | {r.no_tests} | {score} | "
            f"{r.wall_s:.0f} s |" + (f" {r.error.splitlines()[0]}" if r.error else "")
        )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--module", action="append", help="module to mutate (repeatable; default: all)")
    ap.add_argument("--tests", help="pytest arguments replacing the module's default selection (one --module)")
    ap.add_argument("--tree", type=Path, default=REPO, help="checkout to test (default: this repository)")
    ap.add_argument("--workers", type=int, default=1, help="mutants run in parallel (default 1)")
    ap.add_argument("--out", type=Path, help="JSON results (default: in the run's temp directory)")
    ap.add_argument("--keep", action="store_true", help="keep the temp copies (to inspect with mutmut show)")
    ap.add_argument("--timeout-multiplier", type=float, default=5.0)
    ap.add_argument("--timeout-constant", type=float, default=5.0)
    ap.add_argument(
        "--all-tests",
        action="store_true",
        help="every mutant runs the whole selection, not only the tests that called its function (slower)",
    )
    ap.add_argument("--list", action="store_true", help="list the modules and their test selections")
    args = ap.parse_args(argv)

    if args.list:
        for name, (source, tests) in MODULES.items():
            print(f"{name:10s} {source:32s} {shlex.join(tests)}")
        return 0
    try:
        import mutmut  # noqa: F401
    except ImportError:
        print("mutmut is not installed: .venv/bin/pip install mutmut", file=sys.stderr)
        return 2
    names = [resolve_module(m) for m in args.module] if args.module else list(MODULES)
    if args.tests and len(names) != 1:
        raise SystemExit("--tests needs exactly one --module")
    tests = shlex.split(args.tests) if args.tests else None
    tree = args.tree.resolve()
    base = Path(tempfile.mkdtemp(prefix="ava-mutation-"))
    out = args.out or base / "mutation-results.json"
    results: list[ModuleResult] = []
    for name in names:  # one after another: each run already uses --workers processes
        r = run_module(
            name,
            tree,
            tests,
            args.workers,
            base,
            args.keep,
            args.timeout_multiplier,
            args.timeout_constant,
            all_tests=args.all_tests,
        )
        results.append(r)
        print_result(r)
        out.write_text(json.dumps({"tree": str(tree), "results": [asdict(x) for x in results]}, indent=1))
    print_table(results)
    print(f"\nresults: {out}")
    return 1 if any(r.error for r in results) else 0


if __name__ == "__main__":
    sys.exit(main())
