"""Run every test file in its own pytest process, then print one closing line ``N passed, M failed``.

Each file's process frees its memory when it ends (rendered demonstrations, decoded frames, browser
servers), so the whole suite stays within a small machine's memory. Exit status 1 if anything failed.
Usage: ``python tests/run_suite.py [extra pytest args]`` (``make test`` calls it).
"""

from __future__ import annotations

import re
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main(argv: list[str]) -> int:
    files = sorted((ROOT / "tests").glob("test_*.py"))
    totals = {"passed": 0, "failed": 0, "skipped": 0, "error": 0}
    bad: list[str] = []
    t0 = time.time()
    for f in files:
        t = time.time()
        proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(f), *argv],
                              cwd=ROOT, capture_output=True, text=True)
        out = proc.stdout + proc.stderr
        last = [ln for ln in out.strip().splitlines() if re.search(r"\d+ (passed|failed|error|skipped)", ln)]
        summary = last[-1] if last else out.strip().splitlines()[-1] if out.strip() else "no output"
        for key in totals:
            m = re.search(rf"(\d+) {key}", summary)
            if m:
                totals[key] += int(m.group(1))
        if proc.returncode not in (0, 5):
            bad.append(f.name)
            print(out)
            if not re.search(r"\d+ (failed|error)", summary):   # crashed without a summary
                totals["error"] += 1
        print(f"{f.name}: {summary.strip('= ')} ({time.time() - t:.0f} s)", flush=True)
    failed = totals["failed"] + totals["error"]
    print(f"suite: {len(files)} files in {time.time() - t0:.0f} s; failing files: {', '.join(bad) or 'none'}")
    print(f"{totals['passed']} passed, {failed} failed, {totals['skipped']} skipped")
    return 1 if bad or failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
