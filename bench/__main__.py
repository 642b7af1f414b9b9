"""``make bench``: every benchmark module's rows, printed as Markdown tables with ratios to OpenCV."""

from __future__ import annotations

import importlib
import sys

from .common import markdown_table

MODULES = [
    "bench.bench_bundle",
    "bench.bench_detect",
    "bench.bench_detect_wide",
    "bench.bench_tsai",
    "bench.bench_validate",
    "bench.bench_stereo",
    "bench.bench_selfcal",
    "bench.bench_generic",
    "bench.bench_wide",
    "bench.bench_model_selection",
    "bench.bench_verdict_sigma",
    "bench.bench_shared_verdicts",
]


def main(argv: list[str]) -> int:
    wanted = [m for m in MODULES if not argv or any(a in m for a in argv)]
    failed = 0
    for name in wanted:
        mod = importlib.import_module(name)
        print(f"\n## {name.removeprefix('bench.')}\n", flush=True)
        try:
            rows = mod.run()
        except Exception as e:  # one broken bench must not hide the others' figures
            failed += 1
            print(f"failed: {type(e).__name__}: {e}")
            continue
        # a module returns one table (a list of rows) or several, titled ({title: rows})
        tables = rows if isinstance(rows, dict) else {"": rows}
        for title, table in tables.items():
            print((f"### {title}\n\n" if title else "") + markdown_table(table) + "\n", flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
