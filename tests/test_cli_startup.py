"""What the command line's start-up does not do (issue 30, "Start-up and plots"): a biped run on
the hand-derived plant imports neither matplotlib nor pydrake nor Dask, and a run that plots
imports matplotlib only once its simulation has ended. (The start-up's time is measured by
benchmarks/startup.py, never asserted.)"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# the program, noting the heavy modules imported when its first macro step has ended and at its end
NOTING = textwrap.dedent("""
    import json, sys
    from biped_cosim.cosim import master
    HEAVY = ("matplotlib", "pydrake", "dask", "distributed", "PIL", "fmpy", "libcosimpy")
    seen = {}
    def heavy():
        return sorted({name.split(".")[0] for name in sys.modules} & set(HEAVY))
    step = master.Master.step
    def noted(self, *args, **kwargs):
        result = step(self, *args, **kwargs)
        seen.setdefault("first_step", heavy())
        return result
    master.Master.step = noted
    from biped_cosim.app.cli import main
    status = main(sys.argv[2:])
    seen["end"] = heavy()
    with open(sys.argv[1], "w") as stream:
        json.dump(seen, stream)
    sys.exit(status)
""")


def imported(tmp_path, *argv) -> dict:
    record = tmp_path / "imported.json"
    done = subprocess.run([sys.executable, "-c", NOTING, str(record), *argv],
                          capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert done.returncode == 0, done.stderr
    return json.loads(record.read_text())


def test_a_biped_run_without_plots_imports_no_plotting_drake_or_dask(tmp_path):
    seen = imported(tmp_path, "run", "configs/everyday_stairs.toml", "--out", str(tmp_path / "o"),
                    "--no-plots", "--quiet", "--stop-time", "0.03")
    assert seen == {"first_step": [], "end": []}


def test_a_run_that_plots_imports_matplotlib_after_its_simulation(tmp_path):
    seen = imported(tmp_path, "run", "configs/examples/oscillator_pd.toml", "--out",
                    str(tmp_path / "o"), "--quiet", "--stop-time", "0.3")
    assert "matplotlib" not in seen["first_step"] and "matplotlib" in seen["end"]
    assert (tmp_path / "o" / "plots" / "timeseries_plant.png").is_file()
