"""Speed measurements (medians and ratios measured side by side in one run; never timed tests).

`benchmarks.suite` is the `biped-cosim bench` suite; the other modules are also scripts
(`.venv/bin/python benchmarks/NAME.py --help`). See docs/benchmarks.md.
"""
