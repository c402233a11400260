"""Compare two ``irl-gym run`` results.json files value by value (timings, GIF paths and the config layout aside).

usage: python scripts/compare_results.py BEFORE/results.json AFTER/results.json

Prints how many values were compared and each one that differs (exact equality; NaN equals NaN); exit code 1 when
any differs. Used to check that a refactor leaves a seeded run's numbers unchanged.
"""
import json
import math
import sys

SKIP = {"timings_s", "gifs", "config"}


def walk(x, y, path, diffs):
    if isinstance(x, dict) and isinstance(y, dict):
        for k in sorted(set(x) | set(y)):
            if path == "" and k in SKIP:
                continue
            if k not in x or k not in y:
                diffs.append((f"{path}/{k}", "missing on one side"))
                continue
            walk(x[k], y[k], f"{path}/{k}", diffs)
    elif isinstance(x, list) and isinstance(y, list) and len(x) == len(y):
        for i, (u, v) in enumerate(zip(x, y)):
            walk(u, v, f"{path}[{i}]", diffs)
    elif isinstance(x, float) and isinstance(y, float) and math.isnan(x) and math.isnan(y):
        return
    elif x != y:
        diffs.append((path, f"{x!r} != {y!r}"))


def count(x) -> int:
    if isinstance(x, dict):
        return sum(count(v) for v in x.values())
    if isinstance(x, list):
        return sum(count(v) for v in x)
    return 1


def main(argv) -> int:
    if len(argv) != 2:
        print(__doc__.strip().splitlines()[2], file=sys.stderr)
        return 2
    a, b = (json.load(open(p)) for p in argv)
    diffs: list = []
    walk(a, b, "", diffs)
    print(f"{count({k: v for k, v in a.items() if k not in SKIP})} values compared; {len(diffs)} differ")
    for d in diffs[:50]:
        print(*d)
    return 1 if diffs else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
