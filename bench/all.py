"""Run every benchmark to the end, print all their figures, then list the goals missed.

Each script in bench/ runs in its own process (soak for 60 s; `make soak` runs it for 10
minutes); a goal line that a script prints with "NOT MET", or a script that fails, is listed
at the end, and the exit status is then 1. Run with `make bench`.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
SKIP = {"__init__.py", "common.py", "all.py"}
ARGS = {"soak.py": ["--seconds", "60"], "console.py": ["--seconds", "15"]}


def main() -> int:
    scripts = sorted(p for p in HERE.glob("*.py") if p.name not in SKIP)
    missed: list[str] = []
    for script in scripts:
        print(f"== bench/{script.name}", flush=True)
        proc = subprocess.Popen(
            [sys.executable, str(script), *ARGS.get(script.name, [])],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        assert proc.stdout is not None
        for line in proc.stdout:
            print(line, end="", flush=True)
            if "NOT MET" in line:
                missed.append(f"bench/{script.name}: {line.strip()}")
        code = proc.wait()
        if code != 0 and not any(m.startswith(f"bench/{script.name}:") for m in missed):
            missed.append(f"bench/{script.name}: exited with status {code}")
    print("== summary")
    if missed:
        print(f"{len(missed)} goal(s) missed:")
        for m in missed:
            print(f"  {m}")
        return 1
    print(f"every goal of {len(scripts)} benchmark(s) met")
    return 0


if __name__ == "__main__":
    sys.exit(main())
