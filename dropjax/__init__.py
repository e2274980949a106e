"""dropjax: batched, differentiable GPS dropsonde motion and wind retrieval in JAX.

The names a user starts from (the rest lives in the modules: `dropjax.fall`, `dropjax.air`,
`dropjax.wind`, `dropjax.replay`, `dropjax.calibrate`, `dropjax.loop`, `dropjax.io`):

    import jax; jax.config.update("jax_enable_x64", True)   # entry points and tests set it
    import dropjax as dj
    sim = dj.build_simulation(cfg)                            # a config -> validated inputs
    traj = dj.simulate_ensemble(sim.model, sim.params, sim.wind, sim.release_times,
                                sim.release, sim.dt, sim.n_inner, sim.n_save)
"""
from .air import ConstantAir, ProfileAir, StandardAir
from .fall import DragLaw, DragLawFile, fall_speed, terminal_speed
from .integrate import Release, Trajectory, simulate_batch, simulate_ensemble
from .models import SondeParams, get_model
from .simconfig import ConfigError, build_simulation

__version__ = "0.1.0"

__all__ = ["ConstantAir", "ProfileAir", "StandardAir", "DragLaw", "DragLawFile", "fall_speed",
           "terminal_speed", "Release", "Trajectory", "simulate_batch", "simulate_ensemble",
           "SondeParams", "get_model", "ConfigError", "build_simulation", "__version__"]
