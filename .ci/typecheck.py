"""mypy on archcomplete/ (configured in pyproject.toml), held to a ratchet: the errors it finds
may only become fewer. ``.ci/mypy-baseline.txt`` lists, per file and error code, how many
errors were there when the type checker was introduced (most come from the stubs of torch,
ifcopenshell and trimesh being stricter than their use here); a new one fails this check.
Fix errors, then record the smaller counts with ``--update``.

    python .ci/typecheck.py [--update]
"""

from __future__ import annotations

import collections
import importlib.util
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BASELINE = ROOT / ".ci" / "mypy-baseline.txt"
LINE = re.compile(r"^(?P<file>[^:]+):\d+: error: .*\[(?P<code>[a-z-]+)\]$")


def counts(output: str) -> collections.Counter:
    return collections.Counter(f"{m['file']} [{m['code']}]" for m in map(LINE.match, output.splitlines()) if m)


def main() -> int:
    if importlib.util.find_spec("mypy") is None:   # else `python -m mypy` exits 1, which reads as "errors"
        sys.stderr.write(f"mypy is not installed in {sys.executable}'s environment (make setup installs it)\n")
        return 2
    run = subprocess.run([sys.executable, "-m", "mypy"], cwd=ROOT, capture_output=True, text=True)
    if run.returncode not in (0, 1):   # 2: mypy itself failed (bad config, crash)
        sys.stderr.write(run.stdout + run.stderr)
        return run.returncode
    now = counts(run.stdout)
    if "--update" in sys.argv:
        BASELINE.write_text("".join(f"{k} {v}\n" for k, v in sorted(now.items())))
        print(f"recorded {sum(now.values())} errors in {BASELINE.relative_to(ROOT)}")
        return 0
    allowed = collections.Counter({k: int(v) for k, v in (line.rsplit(" ", 1) for line in
                                                          BASELINE.read_text().splitlines() if line.strip())})
    worse = {k: (v, allowed[k]) for k, v in now.items() if v > allowed[k]}
    if worse:
        print("mypy finds errors beyond .ci/mypy-baseline.txt:")
        for key, (n, was) in sorted(worse.items()):
            print(f"  {key}: {n} (baseline {was})")
        print("\n".join(line for line in run.stdout.splitlines()
                        if any(line.startswith(k.split(" ")[0] + ":") for k in worse)))
        return 1
    fewer = sum(allowed.values()) - sum(now.values())
    print(f"mypy: {sum(now.values())} errors, none beyond the baseline"
          + (f" ({fewer} fewer: record them with python .ci/typecheck.py --update)" if fewer > 0 else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
