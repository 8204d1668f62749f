#!/usr/bin/env python3
"""The instruction-count guard: counts the instructions of three cases under valgrind's
callgrind and compares them with the baselines in bench/instructions.toml.

Why instructions and callgrind. Wall time on a shared 2-core machine swings by 2× or more with
whatever else runs (the same 1000-agent run took 2.8 s alone and 6.9 s beside a build), so a
wall-clock threshold either fails at random or catches nothing. Callgrind counts the
instructions the program executes (Ir), which do not depend on the machine's load: the same
binary, inputs and environment give the same count to within a fraction of a percent. It runs
everywhere valgrind runs, where `perf stat -e instructions:u` needs hardware counters that some
of these machines do not expose ("not supported"). It is ~50× slower than the program, so the
cases are short.

The cases, release build, one rayon thread (`RAYON_NUM_THREADS=1`: with more, idle workers spin
for a number of instructions that depends on scheduling):

- `run/paper`: the whole `skein run paper --no-trajectory --no-figures` process — start-up,
  validation, the sampled-data check, 5000 centralized steps, the summary;
- `filter-step/1000`: one decentralized filter step of 1000 agents in a crowd (the example
  crates/skein/examples/filter_step.rs, only its `measured_step` counted);
- `sphere-swap/200`: `skein run sphere-swap --agents 200 --duration 14`, whole process: from
  about 12 s nearly every agent's filter acts in the crowd at the centre.

Usage:
  bench/instructions.py [--target DIR]            count, compare, exit 1 if a case grew > 10 %
  bench/instructions.py --update "why" [...]      count and write the counts as the new baselines,
                                                  with the reason recorded beside each
  bench/instructions.py --print                   count and print, compare with nothing

A case that grows by more than 10 % over its baseline fails the guard, unless the same commit
updates its baseline (with its reason). A case that is more than 10 % cheaper is reported, so
that the baseline can be lowered and the gain kept.
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BASELINE = ROOT / "bench" / "instructions.toml"
LIMIT = 1.10  # a case may grow by at most 10 % over its baseline


def cases(target, tmp):
    skein = str(target / "release" / "skein")
    example = str(target / "release" / "examples" / "filter_step")
    quiet = ["--no-trajectory", "--no-figures", "--quiet"]
    return {
        "run/paper": ([skein, "run", "paper", *quiet, "--out", str(tmp / "paper")], None),
        "filter-step/1000": ([example, "1000"], "*measured_step*"),
        "sphere-swap/200": (
            [skein, "run", "sphere-swap", "--agents", "200", "--duration", "14", *quiet, "--out", str(tmp / "swap")],
            None,
        ),
    }


def count(cmd, toggle, tmp):
    """The instructions callgrind counts for `cmd` (only inside functions matching `toggle`)."""
    out = tmp / "callgrind.out"
    args = ["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}"]
    if toggle:
        args.append(f"--toggle-collect={toggle}")
    env = dict(os.environ, RAYON_NUM_THREADS="1")
    r = subprocess.run(args + cmd, capture_output=True, text=True, env=env)
    if r.returncode != 0:
        sys.exit(f"instructions.py: {' '.join(cmd)} failed under valgrind ({r.returncode}):\n{r.stderr[-2000:]}")
    for line in out.read_text().splitlines():
        if line.startswith(("summary:", "totals:")):
            n = int(line.split()[1])
            out.unlink()
            if n == 0:
                sys.exit(f"instructions.py: callgrind counted nothing for {' '.join(cmd)} (toggle {toggle})")
            return n
    sys.exit(f"instructions.py: no totals in callgrind's output for {' '.join(cmd)}")


def write_baseline(path, counts, old, why):
    lines = [
        "# Instruction counts (callgrind Ir) of the guarded cases: release build, RAYON_NUM_THREADS=1.",
        "# bench/instructions.py (run by .ci/run) fails when a case exceeds its count by more than",
        "# 10 %. A commit that changes a count on purpose rewrites it with",
        '# `python3 bench/instructions.py --update "why"`, which records the reason beside it.',
        "",
    ]
    for name, n in counts.items():
        prev = old.get(name, {})
        reason = why if prev.get("instructions") != n else prev.get("why", why)
        lines += [f'[cases."{name}"]', f"instructions = {n}", f"why = {json.dumps(reason, ensure_ascii=False)}", ""]
    path.write_text("\n".join(lines))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--target", type=Path, default=Path(os.environ.get("CARGO_TARGET_DIR", ROOT / "target")))
    ap.add_argument("--update", metavar="WHY", help="write the counts as the new baselines, for this reason")
    ap.add_argument("--print", action="store_true", help="count and print only")
    ap.add_argument("--baseline", type=Path, default=BASELINE, help="the baseline file (default: %(default)s)")
    args = ap.parse_args()
    if args.update is not None and not args.update.strip():
        sys.exit("instructions.py: --update needs a reason")
    baseline = args.baseline
    old = tomllib.loads(baseline.read_text())["cases"] if baseline.exists() else {}
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        counts = {name: count(cmd, toggle, tmp) for name, (cmd, toggle) in cases(args.target, tmp).items()}
    if args.update is not None:
        write_baseline(baseline, counts, old, args.update.strip())
    failed = []
    print(f"{'case':20} {'instructions':>15} {'baseline':>15} {'ratio':>7}")
    for name, n in counts.items():
        base = old.get(name, {}).get("instructions")
        if base is None or args.print or args.update is not None:
            print(f"{name:20} {n:15,} {'—' if base is None else format(base, ','):>15}")
            if base is None and not (args.print or args.update is not None):
                failed.append(f"{name}: no baseline in {baseline}")
            continue
        ratio = n / base
        verdict = "  grew > 10 %" if ratio > LIMIT else ("  cheaper: lower the baseline" if ratio < 1 / LIMIT else "")
        print(f"{name:20} {n:15,} {base:15,} {ratio:7.3f}{verdict}")
        if ratio > LIMIT:
            failed.append(f"{name}: {n:,} instructions, {ratio:.3f}× its baseline {base:,} (limit {LIMIT}×)")
    if failed:
        sys.exit("instruction-count guard failed:\n  " + "\n  ".join(failed))


if __name__ == "__main__":
    main()
