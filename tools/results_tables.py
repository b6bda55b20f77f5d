"""The tables of the results pages (docs/results/*.md), generated from the JSON files beside them.

    python3 tools/results_tables.py --write       # regenerate every table block in place
    python3 tools/results_tables.py --check       # exit 1 when a page's table differs from its data
    python3 tools/results_tables.py --self-test   # the checker itself, on a page it writes in a temp dir
    python3 tools/results_tables.py --import RESULT.json docs/results/NAME/FILE.json

A page marks each generated table with two HTML comments, each on a line of its own (outside code
fences), and everything between them belongs to this script:

    <!-- table: dog-mujoco-versions/versions-quick.json -->
    ... generated: do not edit by hand ...
    <!-- end table -->

The marker names one or more JSON files, separated by spaces, as paths relative to docs/results/
(a page NAME.md keeps its data in docs/results/NAME/). Several files give one table, their rows in
the order named. The JSON's shape picks the renderer (``RENDERERS`` below):

- ``tools/dog_mujoco_versions.py --json``: one row per policy and mode, each MuJoCo version's mean
  ± SD of the return over the episodes, the paired difference ± its standard error, the episodes;
- the canonical evaluator's own result (``bppo eval --json``, ``bppo.eval/2``) and
  ``tools/sb3_conditions.py``'s ``conditions.json`` (``Diagnosis.to_dict()`` per condition): one row
  per evaluation, trainer, condition, steps, P11 / P10 / P01 at the evaluation margin, mean log
  sigma, E|mu|, the 95th percentile of |mu| and both returns;

each with a paragraph under the table naming the data and this command. Pages without markers are
left alone. ``--import RESULT DEST [--force]`` copies an evaluator result into a page's folder less
its ``trace`` (the first episode's executed actions, most of the file and in no table), refusing to
replace DEST without ``--force``.

``--check`` (run by ``cargo xtask docs`` and so ``cargo xtask test``) regenerates every block and
exits 1 naming each page and block whose text differs, with a short diff; ``--write`` rewrites
those blocks. Exit 2, with one line: a bad argument, an unpaired marker, or a marker naming a
missing or invalid JSON file. ``--root DIR`` reads the pages of DIR instead of docs/results/.
Standard library only, Python 3.10+.
"""

from __future__ import annotations

import argparse
import contextlib
import difflib
import io
import json
import math
import re
import shutil
import sys
import tempfile
import textwrap
from pathlib import Path

DEFAULT_ROOT = Path(__file__).resolve().parent.parent / "docs" / "results"
START = re.compile(r"^<!-- table: (?P<files>\S.*?) -->\s*$")
END = re.compile(r"^<!-- end table -->\s*$")
FENCE = re.compile(r"^\s*(```|~~~)")
COMMAND = "python3 tools/results_tables.py --write"
MAX_DIFF_LINES = 24


class Bad(Exception):
    """A problem reported with one line and exit status 2."""


class Invalid(Exception):
    """A JSON file whose contents no renderer accepts; the message says where."""


# --- numbers --------------------------------------------------------------------------------------


def num(x: float, decimals: int = 1, sign: bool = False) -> str:
    """Fixed decimals, a typographic minus, no negative zero; '–' for a missing value (NaN)."""
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "–"
    s = f"{x:+.{decimals}f}" if sign else f"{x:.{decimals}f}"
    if float(s) == 0.0:
        s = s.replace("-", "+" if sign else "")
    return s.replace("-", "\u2212")


def sci(x: float) -> str:
    """Two significant figures, the exponent without padding: 5.3e-9."""
    if not math.isfinite(x):
        return "–"
    return re.sub(r"e([+-])0*(\d)", lambda m: "e" + ("-" if m.group(1) == "-" else "") + m.group(2), f"{x:.2g}")


def mean_sd(xs: list[float]) -> tuple[float, float]:
    m = sum(xs) / len(xs)
    sd = math.sqrt(sum((x - m) ** 2 for x in xs) / (len(xs) - 1)) if len(xs) > 1 else float("nan")
    return m, sd


def table(header: list[str], rows: list[list[str]]) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return out


# --- tools/dog_mujoco_versions.py --json ----------------------------------------------------------

CONDITIONS = {"executed": "H(a)", "latent": "H(u)", "none": "none", "tanh2-penalty": "Tanh² mean penalty",
              "l2-penalty": "Pre-tanh L2"}
MODES = ("stochastic", "deterministic")


def is_versions(data) -> bool:
    return isinstance(data, dict) and "versions" in data and "rows" in data


def _need(cond: bool, where: str, what: str) -> None:
    if not cond:
        raise Invalid(f"{where}: {what}")


def _number(x, where: str) -> float:
    _need(isinstance(x, (int, float)) and not isinstance(x, bool), where, f"expected a number, found {x!r}")
    return float(x)


def _numbers(xs, where: str) -> list[float]:
    _need(isinstance(xs, list) and len(xs) >= 1, where, "expected a non-empty list of numbers")
    return [_number(x, f"{where}[{i}]") for i, x in enumerate(xs)]


def version_names(data) -> list[str]:
    vs = data["versions"]
    _need(isinstance(vs, list) and len(vs) == 2, "versions", "expected the two workers' versions")
    for i, v in enumerate(vs):
        _need(isinstance(v, dict) and isinstance(v.get("mujoco"), str), f"versions[{i}]", "expected {mujoco: ...}")
    names = [f"MuJoCo {v['mujoco']}" for v in vs]
    _need(names[0] != names[1], "versions", f"both workers ran {names[0]}")
    return names


def policy_label(row: dict) -> str:
    cond = CONDITIONS.get(row["condition"], row["condition"])
    label = f"{cond}, {row['step']:,} steps"
    study = re.search(r"(?:^|/)studies/([^/]+)/runs/", row["run"])
    return label + (f" (`{study.group(1)}`)" if study else "")


def render_versions(datas: list[tuple[str, dict]]) -> list[str]:
    names = None
    rows, notes, start_gap = [], [], 0.0
    for file, data in datas:
        try:
            these = version_names(data)
            _need(names is None or these == names, "versions", f"{these} after {names} in the same table")
            names = these
            _need(isinstance(data["rows"], list) and data["rows"], "rows", "expected a non-empty list")
            for r, row in enumerate(data["rows"]):
                at = f"rows[{r}]"
                _need(isinstance(row, dict), at, "expected an object")
                for key, kind in (("run", str), ("condition", str), ("step", int), ("returns", dict)):
                    _need(isinstance(row.get(key), kind) and not isinstance(row.get(key), bool), f"{at}.{key}",
                          f"expected {kind.__name__}, found {row.get(key)!r}")
                gap = _number(row.get("largest_start_difference"), f"{at}.largest_start_difference")
                start_gap = max(start_gap, gap)
                label = policy_label(row)
                for mode in MODES:
                    returns = []
                    for name in names:
                        got = row["returns"].get(name)
                        _need(isinstance(got, dict), f"{at}.returns", f"no {name!r}")
                        returns.append(_numbers(got.get(mode), f"{at}.returns[{name!r}].{mode}"))
                    n = len(returns[0])
                    _need(len(returns[1]) == n, f"{at}.returns", f"{mode}: {n} against {len(returns[1])} episodes")
                    diff = row.get(f"{mode}_difference")
                    _need(isinstance(diff, list) and len(diff) == 2, f"{at}.{mode}_difference", "expected [mean, SE]")
                    d_mean = _number(diff[0], f"{at}.{mode}_difference[0]")
                    d_se = _number(diff[1], f"{at}.{mode}_difference[1]")
                    paired = sum(b - a for a, b in zip(*returns)) / n
                    _need(math.isclose(paired, d_mean, rel_tol=1e-9, abs_tol=1e-9), f"{at}.{mode}_difference[0]",
                          f"{d_mean!r}, but the returns' mean paired difference is {paired!r}")
                    cells = [f"{num(m)} ± {num(sd)}" for m, sd in map(mean_sd, returns)]
                    rows.append([label, mode, *cells, f"{num(d_mean, sign=True)} ± {num(d_se)}", str(n)])
                notes.append(f"`{row['run']}`" + (f" {num(row['seconds'] / 60)} min" if isinstance(
                    row.get("seconds"), (int, float)) else ""))
            seed = data.get("eval_seed")
            _need(isinstance(seed, int), "eval_seed", f"expected an integer, found {seed!r}")
        except (KeyError, TypeError) as e:
            raise Invalid(f"{file}: missing or mistyped {e}") from None
        except Invalid as e:
            raise Invalid(f"{file}: {e}") from None
    vs = datas[0][1]["versions"]
    with_dm = [f"{n} with dm_control {v['dm_control']}" if "dm_control" in v else n for n, v in zip(names, vs)]
    a, b = (n.removeprefix("MuJoCo ") for n in names)
    header = ["policy", "mode", names[0], names[1], f"{b} \u2212 {a} (paired SE)", "episodes"]
    seeds = sorted({d["eval_seed"] for _, d in datas})
    files = ", ".join(f"`{f}`" for f, _ in datas)
    note = (f"Generated from {files} by `{COMMAND}`: {with_dm[0]} against {with_dm[1]}, eval seed "
            f"{', '.join(map(str, seeds))}; each version's column is the mean ± SD (n − 1) of the return over the "
            f"episodes, the difference the mean paired difference ± its standard error. The first observations "
            f"of the two versions agree to {sci(start_gap)} in every episode. Runs, with the minutes each took "
            f"for its four sets of episodes: {'; '.join(notes)}.")
    return table(header, rows) + ["", *textwrap.wrap(note, 100, break_long_words=False, break_on_hyphens=False)]


# --- the canonical evaluator's results: bppo eval --json, tools/sb3_conditions.py ------------------

CONDITION_ORDER = ("latent", "none", "executed", "tanh2-penalty", "l2-penalty")


def is_evaluation(data) -> bool:
    return isinstance(data, dict) and data.get("schema") in ("bppo.eval/2", "bppo.sb3_conditions/1")


def _evaluations(file: str, data: dict) -> list[tuple[str, str, int, dict, float | None]]:
    """(trainer, condition, steps, bppo.eval/2 document, training seconds) of every evaluation in a file."""
    if data["schema"] == "bppo.eval/2":
        run, checkpoint = data.get("run"), data.get("checkpoint")
        _need(isinstance(run, dict) and isinstance(run.get("condition"), str), "run", "expected {condition: ...}")
        _need(isinstance(checkpoint, dict) and isinstance(checkpoint.get("step"), int), "checkpoint",
              "expected {step: ...}")
        return [("bppo", run["condition"], checkpoint["step"], data, None)]
    trainer, steps, conditions = data.get("trainer"), data.get("steps"), data.get("conditions")
    _need(isinstance(trainer, str), "trainer", f"expected a string, found {trainer!r}")
    _need(isinstance(steps, int), "steps", f"expected an integer, found {steps!r}")
    _need(isinstance(conditions, dict) and conditions, "conditions", "expected a non-empty object")
    out = []
    for cond in sorted(conditions, key=lambda c: (CONDITION_ORDER + (c,)).index(c)):
        entry = conditions[cond]
        _need(isinstance(entry, dict) and isinstance(entry.get("diagnosis"), dict), f"conditions.{cond}",
              "expected {diagnosis: ...}")
        seconds = entry.get("train_seconds")
        name = trainer.split(" (")[0].replace("stable-baselines3", "SB3")
        out.append((name, cond, steps, entry["diagnosis"],
                    _number(seconds, f"conditions.{cond}.train_seconds") if seconds is not None else None))
    return out


def render_evaluations(datas: list[tuple[str, dict]]) -> list[str]:
    rows, settings, revisions, seconds = [], set(), [], []
    for file, data in datas:
        try:
            for trainer, cond, steps, ev, secs in _evaluations(file, data):
                at = f"{trainer} {cond}"
                st = ev["settings"]
                settings.add((_number(st["margin"], f"{at}: settings.margin"), st["eval_seed"], ev["protocol"]))
                geometry = ev.get("geometry")
                _need(isinstance(geometry, dict), f"{at}: geometry", "expected the geometry report (a Gaussian head)")
                row0 = geometry["margins"][0]
                _need(math.isclose(_number(row0["margin"], f"{at}: geometry.margins[0].margin"),
                                   _number(st["margin"], f"{at}: settings.margin")),
                      f"{at}: geometry.margins[0]", "is not at the evaluation margin")
                cells = [num(100 * _number(row0[k], f"{at}: geometry.margins[0].{k}"), 2) for k in ("p11", "p10", "p01")]
                returns = []
                for mode in MODES:
                    xs = _numbers(ev[mode]["returns"], f"{at}: {mode}.returns")
                    _need(len(xs) == ev["episodes"], f"{at}: {mode}.returns", f"{len(xs)} episodes, not {ev['episodes']}")
                    # The evaluator's own mean and SD; the mean is checked against the returns.
                    stated = _number(ev[mode]["return_mean"], f"{at}: {mode}.return_mean")
                    sd = _number(ev[mode]["return_sd"], f"{at}: {mode}.return_sd")
                    m = sum(xs) / len(xs)
                    _need(math.isclose(m, stated, rel_tol=1e-9, abs_tol=1e-9), f"{at}: {mode}.return_mean",
                          f"{stated!r}, but its returns' mean is {m!r}")
                    returns.append(f"{num(stated)} ± {num(sd)}")
                rows.append([trainer, CONDITIONS.get(cond, cond), f"{steps:,}", *cells,
                             num(_number(geometry["mean_log_std"], f"{at}: geometry.mean_log_std"), 3, sign=True),
                             num(_number(geometry["mean_abs_mu"], f"{at}: geometry.mean_abs_mu"), 3),
                             num(_number(geometry["abs_mu_quantiles"]["p95"], f"{at}: abs_mu_quantiles.p95"), 3),
                             *returns, str(ev["episodes"])])
                code = ev["evaluator_revision"]["code"]
                revisions.append(f"{trainer} {CONDITIONS.get(cond, cond)} {code[:7] if len(code) == 40 else code}")
                if secs is not None:
                    seconds.append(f"{CONDITIONS.get(cond, cond)} {secs:,.0f} s")
        except (KeyError, TypeError, IndexError) as e:
            raise Invalid(f"{file}: missing or mistyped {e}") from None
        except Invalid as e:
            raise Invalid(f"{file}: {e}") from None
    _need(len(settings) == 1, "settings", f"the evaluations differ in margin, eval seed or protocol: {sorted(settings)}")
    margin, seed, protocol = settings.pop()
    header = ["trainer", "condition", "steps", "P11 %", "P10 %", "P01 %", "mean log σ", "E\\|μ\\|", "\\|μ\\| p95",
              "return (stoch.)", "return (det.)", "episodes"]
    # A column equal in every row moves to the note, so that the table fits a page's width.
    common = []
    for name, words in (("episodes", "{} + {} episodes per row"), ("steps", "every policy at {} steps")):
        k = header.index(name)
        if len(rows) > 1 and len({r[k] for r in rows}) == 1:
            common.append(words.format(rows[0][k], rows[0][k]) if name == "episodes" else words.format(rows[0][k]))
            header.pop(k)
            for r in rows:
                r.pop(k)
    files = ", ".join(f"`{f}`" for f, _ in datas)
    codes = {r.rsplit(" ", 1)[1] for r in revisions}
    revision_note = (f"Evaluator revision {codes.pop()} for every row." if len(codes) == 1
                     else f"Evaluator revisions: {'; '.join(revisions)}.")
    note = (f"Generated from {files} by `{COMMAND}`: the canonical evaluator ({protocol}, eval seed {seed}); "
            f"P11 / P10 / P01 analytic on the stochastic episodes' visited states at the {num(100 * margin, 0)}% "
            f"margin, mean log σ, E|μ| and the 95th percentile of |μ| over the same states and dimensions, "
            f"returns the mean ± SD (n − 1) over the episodes{'; ' + ', '.join(reversed(common)) if common else ''}. "
            f"{revision_note}")
    if seconds:
        note += f" Training time of the SB3 runs: {'; '.join(seconds)}."
    return table(header, rows) + ["", *textwrap.wrap(note, 100, break_long_words=False, break_on_hyphens=False)]


# (name, whether a JSON document has this renderer's shape, renderer of [(file, document)] to lines)
RENDERERS = [("dog_mujoco_versions.py --json", is_versions, render_versions),
             ("bppo eval --json / sb3_conditions.py", is_evaluation, render_evaluations)]


def import_result(source: Path, dest: Path, force: bool) -> int:
    """Copies an evaluator result into a page's data folder, less its ``trace`` (the first episode's
    300 x d executed actions, most of the file and in no table)."""
    try:
        data = json.loads(source.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise Bad(f"--import {shown(source)}: cannot read it as JSON ({e})") from None
    if not any(fits(data) for _, fits, _ in RENDERERS):
        known = ", ".join(name for name, _, _ in RENDERERS)
        raise Bad(f"--import {shown(source)}: not a result any table renders (known: {known})")
    if dest.exists() and not force:
        raise Bad(f"--import: {shown(dest)} exists (pass --force to replace it)")
    if not dest.parent.is_dir():
        raise Bad(f"--import: {shown(dest.parent)} is not a directory")
    if isinstance(data, dict):
        data.pop("trace", None)
    tmp = dest.with_name(dest.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=1, sort_keys=True) + "\n", encoding="utf-8")
    tmp.replace(dest)
    print(f"results_tables.py: wrote {shown(dest)} from {shown(source)}")
    return 0


# --- pages ----------------------------------------------------------------------------------------


def shown(path: Path) -> str:
    with contextlib.suppress(ValueError):
        return str(path.resolve().relative_to(Path.cwd().resolve()))
    return str(path)


def blocks(page: Path, lines: list[str]):
    """(start line index, end line index, [files]) of every table block, in order."""
    fence, start, out = None, None, []
    for i, line in enumerate(lines):
        f = FENCE.match(line)
        if f:
            fence = None if fence == f.group(1) else (fence or f.group(1))
            continue
        if fence:
            continue
        if START.match(line):
            if start is not None:
                raise Bad(f"{shown(page)}:{i + 1}: a table marker inside the block opened at line {start + 1}")
            start = i
        elif END.match(line):
            if start is None:
                raise Bad(f"{shown(page)}:{i + 1}: `<!-- end table -->` without a `<!-- table: ... -->` above it")
            out.append((start, i, START.match(lines[start]).group("files").split()))
            start = None
    if start is not None:
        raise Bad(f"{shown(page)}:{start + 1}: `{lines[start].strip()}` has no `<!-- end table -->` below it")
    return out


def render(root: Path, page: Path, line: int, files: list[str]) -> list[str]:
    datas = []
    for f in files:
        path = root / f
        where = f"{shown(page)}:{line}: the table marker names {f}"
        if not path.is_file():
            raise Bad(f"{where}, which does not exist ({shown(path)})")
        try:
            datas.append((f, json.loads(path.read_text(encoding="utf-8"))))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            raise Bad(f"{where}, which is not valid JSON ({e})") from None
    for name, fits, renderer in RENDERERS:
        if all(fits(d) for _, d in datas):
            try:
                return renderer(datas)
            except Invalid as e:
                raise Bad(f"{shown(page)}:{line}: invalid for {name}: {e}") from None
    known = ", ".join(name for name, _, _ in RENDERERS)
    raise Bad(f"{shown(page)}:{line}: no renderer takes {' '.join(files)} (known: {known})")


def run(root: Path, write: bool) -> int:
    if not root.is_dir():
        raise Bad(f"--root {root}: not a directory")
    differing = 0
    for page in sorted(root.glob("*.md")):
        text = page.read_text(encoding="utf-8")
        lines = text.split("\n")
        new = list(lines)
        # Back to front, so that earlier indices stay valid as blocks change length.
        for start, end, files in reversed(blocks(page, lines)):
            body = ["", *render(root, page, start + 1, files), ""]
            if lines[start + 1:end] == body:
                continue
            differing += 1
            if write:
                print(f"{shown(page)}:{start + 1}: rewrote the table from {' '.join(files)}")
            else:
                diff = list(difflib.unified_diff(lines[start + 1:end], body, "page", "regenerated", lineterm="", n=0))
                diff = diff[2:]  # the file names; the message below names both
                more = len(diff) - MAX_DIFF_LINES
                print(f"{shown(page)}:{start + 1}: the table `{lines[start].strip()}` differs from its data "
                      f"(- the page, + regenerated; `{COMMAND}` rewrites it):", file=sys.stderr)
                for d in diff[:MAX_DIFF_LINES]:
                    print("    " + d, file=sys.stderr)
                if more > 0:
                    print(f"    ... and {more} more lines", file=sys.stderr)
            new[start + 1:end] = body
        if write and new != lines:
            page.write_text("\n".join(new), encoding="utf-8")
    if differing and not write:
        print(f"results_tables.py --check: {differing} table(s) differ from their data", file=sys.stderr)
        return 1
    return 0


# --- the self-test --------------------------------------------------------------------------------


def fixture() -> dict:
    """A small document of tools/dog_mujoco_versions.py --json's shape (numbers made up)."""
    names = ["MuJoCo 3.17.0", "MuJoCo 3.3.0"]
    rows = []
    for run, cond, base in (("studies/quick/runs/executed-s0", "executed", 200.0), ("runs/latent", "latent", 150.0)):
        returns = {n: {m: [base + 7.25 * i + 3.5 * k + (i * i % 3) * (k + 1) - 11.0 * (m == "deterministic")
                           for i in range(4)] for m in MODES} for k, n in enumerate(names)}
        row = {"run": run, "condition": cond, "step": 409600, "returns": returns,
               "largest_start_difference": 5.3e-9, "seconds": 444.0}
        for m in MODES:
            d = [b - a for a, b in zip(returns[names[0]][m], returns[names[1]][m])]
            mean, sd = mean_sd(d)
            row[f"{m}_difference"] = [mean, sd / math.sqrt(len(d))]
        rows.append(row)
    return {"versions": [{"mujoco": "3.17.0", "dm_control": "1.0.50"}, {"mujoco": "3.3.0", "dm_control": "1.0.28"}],
            "eval_seed": 0, "rows": rows}


def eval_fixture(condition: str, p11: float) -> dict:
    """A small document of ``bppo eval --json``'s shape (numbers made up), with a trace."""
    returns = [100.0 + 10.0 * i + p11 for i in range(3)]
    return {"schema": "bppo.eval/2", "protocol": "canonical-v1", "episodes": 3,
            "settings": {"episodes": 3, "eval_seed": 0, "margin": 0.05},
            "evaluator_revision": {"code": "0123456789abcdef0123456789abcdef01234567", "settings_hash": "x"},
            "run": {"condition": condition, "head": "tanh", "seed": 0}, "checkpoint": {"step": 245760},
            "stochastic": {"returns": returns, "return_mean": sum(returns) / 3, "return_sd": mean_sd(returns)[1]},
            "deterministic": {"returns": returns[::-1], "return_mean": sum(returns) / 3,
                              "return_sd": mean_sd(returns)[1]},
            "geometry": {"margins": [{"margin": 0.05, "p11": p11, "p10": p11 / 10, "p01": p11 / 2}],
                         "mean_log_std": -0.25, "mean_abs_mu": 0.4, "abs_mu_quantiles": {"p95": 1.1}},
            "trace": {"y": [0.5] * 64}}


def self_test() -> int:
    failures = []

    def quiet(*argv: str) -> tuple[int, str]:
        err = io.StringIO()
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            code = main(list(argv))
        return code, err.getvalue()

    def expect(what: str, want: int, *argv: str) -> str:
        code, err = quiet(*argv)
        if code != want:
            failures.append(f"{what}: exit {code}, expected {want}{': ' + err.strip() if err.strip() else ''}")
        return err

    tmp = Path(tempfile.mkdtemp(prefix="results-tables-"))
    try:
        root = tmp / "results"
        (root / "page").mkdir(parents=True)
        (root / "page" / "data.json").write_text(json.dumps(fixture(), indent=1), encoding="utf-8")
        page = root / "page.md"
        page.write_text("# A page\n\nProse.\n\n<!-- table: page/data.json -->\n<!-- end table -->\n\nMore prose.\n"
                        "\n```md\n<!-- table: not/a/block.json -->\n```\n", encoding="utf-8")
        (root / "plain.md").write_text("# No markers here\n", encoding="utf-8")
        r = ["--root", str(root)]
        expect("--check on a page whose block is still empty", 1, "--check", *r)
        expect("--write", 0, "--write", *r)
        written = page.read_text(encoding="utf-8")
        if "| H(a), 409,600 steps (`quick`) | stochastic |" not in written or "More prose." not in written:
            failures.append("--write: the page lacks the expected row or lost its prose")
        expect("--check on the freshly written page", 0, "--check", *r)
        expect("--write a second time", 0, "--write", *r)
        if page.read_text(encoding="utf-8") != written:
            failures.append("--write a second time changed the page")
        number = re.search(r"\| (\d+\.\d) ± ", written)
        if number is None:
            failures.append("--write: no number in the written table")
        else:
            altered = written[:number.start(1)] + f"{float(number.group(1)) + 0.1:.1f}" + written[number.end(1):]
            page.write_text(altered, encoding="utf-8")
            err = expect("--check after one number in the table was altered", 1, "--check", *r)
            if "page.md:5:" not in err:
                failures.append(f"--check after the alteration does not name the page and block: {err.strip()}")
        page.write_text(written + "\n<!-- table: page/missing.json -->\n<!-- end table -->\n", encoding="utf-8")
        err = expect("--check with a marker naming a missing file", 2, "--check", *r)
        if "missing.json" not in err or len(err.strip().splitlines()) != 1:
            failures.append(f"--check with a missing file: not one line naming it: {err.strip()}")
        (root / "page" / "bad.json").write_text('{"versions": [], "rows": []}', encoding="utf-8")
        page.write_text(written + "\n<!-- table: page/bad.json -->\n<!-- end table -->\n", encoding="utf-8")
        expect("--check with a marker naming an invalid file", 2, "--check", *r)
        page.write_text(written + "\n<!-- table: page/data.json -->\n", encoding="utf-8")
        expect("--check with an unclosed marker", 2, "--check", *r)
        expect("--root naming a missing directory", 2, "--check", "--root", str(tmp / "nowhere"))
        # The evaluator's results: imported less their trace, rendered, checked.
        (tmp / "latent.json").write_text(json.dumps(eval_fixture("latent", 0.2)), encoding="utf-8")
        (tmp / "executed.json").write_text(json.dumps(eval_fixture("executed", 0.1)), encoding="utf-8")
        page.write_text(written + "\n<!-- table: page/latent.json page/executed.json -->\n<!-- end table -->\n",
                        encoding="utf-8")
        expect("--import", 0, "--import", str(tmp / "latent.json"), str(root / "page" / "latent.json"))
        if "trace" in json.loads((root / "page" / "latent.json").read_text(encoding="utf-8")):
            failures.append("--import kept the trace")
        expect("--import onto an existing file", 2, "--import", str(tmp / "executed.json"),
               str(root / "page" / "latent.json"))
        if json.loads((root / "page" / "latent.json").read_text(encoding="utf-8"))["run"]["condition"] != "latent":
            failures.append("--import onto an existing file replaced it")
        (tmp / "other.json").write_text('{"schema": "something/1"}', encoding="utf-8")
        expect("--import of a file no table renders", 2, "--import", str(tmp / "other.json"),
               str(root / "page" / "other.json"))
        expect("--force without --import", 2, "--check", "--force", *r)
        expect("--import", 0, "--import", str(tmp / "executed.json"), str(root / "page" / "executed.json"))
        expect("--write with the evaluator's results", 0, "--write", *r)
        evaluated = page.read_text(encoding="utf-8")
        if ("| bppo | H(u) | 20.00 | 2.00 | 10.00 | −0.250 | 0.400 | 1.100 | 110.2 ± 10.0 | 110.2 ± 10.0 |"
                not in evaluated or "every policy at 245,760 steps, 3 + 3 episodes per row" not in " ".join(evaluated.split())):
            failures.append("--write: the evaluator's table lacks the expected H(u) row:\n" + evaluated)
        expect("--check on the evaluator's table", 0, "--check", *r)
        doc = json.loads((root / "page" / "executed.json").read_text(encoding="utf-8"))
        doc["stochastic"]["return_mean"] += 1.0
        (root / "page" / "executed.json").write_text(json.dumps(doc), encoding="utf-8")
        expect("--check with a return mean that disagrees with its returns", 2, "--check", *r)
        expect("no mode", 2)
        expect("an unknown argument", 2, "--check", "--frobnicate")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    for f in failures:
        print(f"results_tables.py --self-test: FAILED {f}", file=sys.stderr)
    if failures:
        return 1
    print("results_tables.py --self-test: ok")
    return 0


# --- the command ----------------------------------------------------------------------------------


class Parser(argparse.ArgumentParser):
    def error(self, message: str):
        raise Bad(message)


def main(argv: list[str] | None = None) -> int:
    p = Parser(prog="results_tables.py", description=__doc__.split("\n\n")[0],
               formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__.split("\n\n", 1)[1])
    mode = p.add_mutually_exclusive_group(required=True)
    mode.add_argument("--write", action="store_true", help="rewrite every table block from its JSON")
    mode.add_argument("--check", action="store_true", help="exit 1 when a block differs from its JSON")
    mode.add_argument("--self-test", action="store_true", help="check this checker on pages in a temp dir")
    mode.add_argument("--import", nargs=2, type=Path, metavar=("RESULT", "DEST"), dest="import_",
                      help="copy an evaluator result (bppo eval --json) to DEST, less its trace")
    p.add_argument("--force", action="store_true", help="with --import: replace an existing DEST")
    p.add_argument("--root", type=Path, default=DEFAULT_ROOT, help="the pages' directory (default: docs/results)")
    try:
        args = p.parse_args(argv)
        if args.self_test:
            return self_test()
        if args.force and not args.import_:
            raise Bad("--force applies only to --import")
        if args.import_:
            return import_result(*args.import_, force=args.force)
        return run(args.root, write=args.write)
    except Bad as e:
        print(f"results_tables.py: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
