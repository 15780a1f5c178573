"""The co-simulation master: configs, validation, the fixed-step engine, results and plots.

Public entry points::

    from cosim import run_system, load_system, ConfigError
    result = run_system("configs/examples/oscillator_pd.toml", "runs/demo",
                        overrides=["plant.mass=2.0"], stop_time=3.0)

See docs/cosim.md.
"""

from cosim.checking import System, load_system
from cosim.config import Override, SystemConfig, parse_override
from cosim.issues import ConfigError, Issue
from cosim.master import ComponentFailure, Master, MasterState
from cosim.run import RunInterrupted, RunResult, SimulationError, run_system

__all__ = ["run_system", "RunResult", "RunInterrupted", "SimulationError", "load_system", "System",
           "SystemConfig", "Override", "parse_override", "ConfigError", "Issue", "Master",
           "MasterState", "ComponentFailure"]
