"""Inclusive share of each function in a py-spy raw profile: ``python summarize.py PROFILE.txt[.gz] [TOP]``."""
import gzip
import sys
from collections import Counter

total, inclusive = 0, Counter()
for line in (gzip.open if sys.argv[1].endswith(".gz") else open)(sys.argv[1], "rt"):
    stack, n = line.rsplit(" ", 1)
    total += int(n)
    for name in {f.split(" (")[0] for f in stack.split(";")}:
        inclusive[name] += int(n)
print(f"{total} samples")
for name, n in inclusive.most_common(int(sys.argv[2]) if len(sys.argv) > 2 else 25):
    print(f"{100 * n / total:5.1f} %  {name}")
