"""Apply RULE.md: the metrics of run pairs (before, after) equal to the bit but for wall times.

``python studies/restructure/compare.py BEFORE1 AFTER1 [BEFORE2 AFTER2 ...]``: prints one line per pair
and every differing key; exits 1 if any pair breaks the rule.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def timed(key: str) -> bool:
    """A key that measures wall time or the cache's state (exempt from the rule)."""
    return (
        key in ("seconds", "reused", "speedup_mean")
        or key.endswith("_seconds")
        or "_ms_" in key
        or key.endswith("_saved_ms_per_step_est")
    )


def differences(before: dict, after: dict) -> list[str]:
    out = []
    for sec in sorted(set(before) | set(after)):
        a, b = before.get(sec), after.get(sec)
        if a is None or b is None:
            out.append(f"{sec}: only in {'after' if a is None else 'before'}")
            continue
        for k in sorted(set(a) | set(b)):
            if k not in a or k not in b:
                out.append(f"{sec}.{k}: only in {'after' if k not in a else 'before'}")
            elif not timed(k) and a[k] != b[k]:
                out.append(f"{sec}.{k}: {a[k]!r} -> {b[k]!r}")
    return out


def main(argv: list[str]) -> int:
    if len(argv) % 2 or not argv:
        raise SystemExit(__doc__)
    bad = 0
    for before, after in zip(argv[::2], argv[1::2]):
        m0, m1 = (json.loads((Path(p) / "metrics.json").read_text()) for p in (before, after))
        diff = differences(m0, m1)
        n = sum(len(v) for v in m0.values() if isinstance(v, dict))
        print(f"{before} vs {after}: {n} keys, {len(diff)} differences{'' if diff else ' (bit-identical)'}")
        for d in diff:
            print("   ", d)
        bad += bool(diff)
    return int(bad > 0)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
