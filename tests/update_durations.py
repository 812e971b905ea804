"""Write ``tests/durations.json`` (seconds per test file) from a pytest log run with ``--durations=0``.

``tests/conftest.py`` runs the files in that order, longest first, so that with ``make test``'s
two ``loadfile`` workers no long file starts last while the other worker idles. A stale or missing
entry only changes the order, never what runs. Usage::

    XLA_FLAGS="--xla_force_host_platform_device_count=2 --xla_backend_optimization_level=0" \\
        .venv/bin/python -m pytest -n 2 --dist loadfile --durations=0 > LOG; python tests/update_durations.py LOG

For the slow tier (``make test-slow``'s order, ``tests/durations_slow.json``)::

    .venv/bin/python -m pytest -n 2 --dist loadfile --durations=0 -m slow > LOG; python tests/update_durations.py --slow LOG
"""
import collections
import json
import os
import re
import sys

LINE = re.compile(r"^([\d.]+)s (?:call|setup|teardown)\s+(\S+?)::")


def main(argv=None):
    args = list(argv if argv is not None else sys.argv[1:])
    slow = "--slow" in args
    log = [a for a in args if a != "--slow"][0]
    per = collections.Counter()
    with open(log) as fh:
        for line in fh:
            m = LINE.match(line)
            if m:
                per[m.group(2)] += float(m.group(1))
    out = os.path.join(os.path.dirname(os.path.abspath(__file__)), "durations_slow.json" if slow else "durations.json")
    with open(out, "w") as fh:
        json.dump({f: round(s, 1) for f, s in sorted(per.items())}, fh, indent=0)
        fh.write("\n")
    print(f"{out}: {len(per)} files, {sum(per.values()):.0f} s")


if __name__ == "__main__":
    main()
