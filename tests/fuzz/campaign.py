"""The long fuzz campaign (``make fuzz``): the strategies of ``strategies.py`` against every
reader, with a per-input timeout, counting inputs, refusals, tracebacks and hangs.

    .venv/bin/python tests/fuzz/campaign.py --examples 20000 --seed 14 --timeout 10

Each reader gets ``--examples`` inputs from hypothesis seeded with ``--seed`` (the same seed
gives the same inputs). An input that raises anything but an AgrinavError is a traceback, one
that runs past ``--timeout`` seconds a hang (a timer interrupts Python code; a hang inside C
code is ended by faulthandler, which dumps the stack and exits 3); hypothesis then shrinks
the input and prints it. The summary goes to stdout and ``--out`` (JSON); the exit code is 1
when any reader had a traceback or a hang.
"""

from __future__ import annotations

import argparse
import faulthandler
import json
import signal
import sys
import time
import traceback
from pathlib import Path

_HERE = Path(__file__).resolve().parent
# tests/ for tests/support; the repository before it, or tests/agrinav (a folder without
# __init__) would be taken for the agrinav package
sys.path[:0] = [str(_HERE), str(_HERE.parents[1]), str(_HERE.parent)]

from hypothesis import HealthCheck, given, seed, settings  # noqa: E402
from readers import READERS, run_reader  # noqa: E402
from strategies import STRATEGIES  # noqa: E402


class Hang(Exception):
    """An input ran past the per-input timeout."""


def _alarm(_sig: int, _frame: object) -> None:
    raise Hang("input ran past the per-input timeout")


def fuzz_reader(reader: str, examples: int, seed_value: int, timeout_s: float) -> dict:
    """Run one reader's campaign; returns its counts (and the failure, if any)."""
    counts = {"inputs": 0, "ok": 0, "refused": 0, "tracebacks": 0, "hangs": 0}

    @seed(seed_value)
    @settings(max_examples=examples, database=None, deadline=None, derandomize=False,
              suppress_health_check=list(HealthCheck), print_blob=True)
    @given(STRATEGIES[reader])
    def one(data: str | bytes) -> None:
        counts["inputs"] += 1
        signal.setitimer(signal.ITIMER_REAL, timeout_s)
        faulthandler.dump_traceback_later(3 * timeout_s, exit=True)
        try:
            counts[run_reader(reader, data)] += 1
        finally:
            signal.setitimer(signal.ITIMER_REAL, 0)
            faulthandler.cancel_dump_traceback_later()

    t0 = time.process_time()
    try:
        one()
    except Hang:
        counts["hangs"] += 1
        counts["failure"] = traceback.format_exc(limit=8)
    except Exception:  # noqa: BLE001 - a traceback is what the campaign looks for
        counts["tracebacks"] += 1
        counts["failure"] = traceback.format_exc(limit=8)
    counts["cpu_s"] = round(time.process_time() - t0, 1)
    return counts


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--examples", type=int, default=10_000, help="inputs per reader")
    ap.add_argument("--seed", type=int, default=14, help="hypothesis seed")
    ap.add_argument("--timeout", type=float, default=10.0, help="per-input timeout, s")
    ap.add_argument("--readers", nargs="+", default=sorted(READERS), choices=sorted(READERS))
    ap.add_argument("--out", type=Path, default=Path("out/fuzz/summary.json"))
    args = ap.parse_args(argv)
    signal.signal(signal.SIGALRM, _alarm)
    results = {}
    for reader in args.readers:
        r = fuzz_reader(reader, args.examples, args.seed, args.timeout)
        results[reader] = r
        print(f"{reader:17s} {r['inputs']:7d} inputs  {r['ok']:7d} read  {r['refused']:7d} "
              f"refused  {r['tracebacks']} tracebacks  {r['hangs']} hangs  "
              f"{r['cpu_s']:7.1f} CPU s", flush=True)
        if "failure" in r:
            print(r["failure"], file=sys.stderr, flush=True)
    total = {k: sum(r[k] for r in results.values())
             for k in ("inputs", "tracebacks", "hangs")}
    print(f"seed {args.seed}, timeout {args.timeout:g} s: {total['inputs']} inputs, "
          f"{total['tracebacks']} tracebacks, {total['hangs']} hangs")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"seed": args.seed, "timeout_s": args.timeout,
                                    "readers": results, "total": total}, indent=2) + "\n")
    return 1 if total["tracebacks"] or total["hangs"] else 0


if __name__ == "__main__":
    raise SystemExit(main())
