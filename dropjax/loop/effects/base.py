"""The candidate-effect interface and the settings every effect reads.

An effect is one small final class (one module per family: :mod:`.density`, :mod:`.drag`,
:mod:`.motion`, :mod:`.pendulum`, :mod:`.noise`) that knows all of itself: its shared
parameters (names, initial values, bounds), when it applies (and what it nests in), its
contribution to the fall speed and how it reports its fitted values. The
:class:`~.model.Model` and the fitting code loop over a model's effects and call these methods;
they never test an effect's name (the registry ``model.EFFECTS`` maps names to effects for
selection and configs only).

:class:`Effect` holds what every effect has (with neutral defaults: no parameters, no
contribution). What only some effects do is a small protocol of its own, implemented by those
effects and asked for with ``isinstance``:

- :class:`LocalEffect`: per-sonde (local) parameters, fitted in closed form per sonde
  (``sonde_drag_scatter``'s factor q_s, ``pendulum``'s amplitudes); their values are the
  effect's own frozen state in ``model.local[name]`` (:class:`LocalState`).
- :class:`Projected`: shared parameters that enter linearly and are projected out of the
  nonlinear fit (``vertical_air_motion``'s layer w).
- :class:`MultiStart`: more starting points of the nonlinear fit (``release_transient``).
- :class:`Ablated`: an effect of the baseline reported by its ablations (``air_density``).
- :class:`VarianceTested`: a per-sonde variance scored by its own test (role 'variance').

The fall speed of a model (see :func:`~.fallspeed.predict_parts`) is built in stages, each a
hook of :class:`Effect`: density (``add_to`` switches ``model.density``) -> gravity
(``gravity``) -> ``log K`` (``log_k``) -> the drag law (``drag_law``) -> per-sonde factor
(a factor :class:`LocalEffect`'s ``local_value``) -> shared additive terms (``additive``) ->
local additive terms (an additive :class:`LocalEffect`'s ``local_value``).

One name for the drag scale: every drag effect's shared parameter is a log factor ``log_c``
on K = m / (CD A) (``log_c``, ``log_c_<type>``, ``log_c_<group>``); ``dropjax.fall``'s
``DragLaw.cd_scale`` is ``exp(-sum of them)`` (CD is divided by the factor on K), and
``fall.fall_speed_from_log_k``'s ``log_scale`` argument is the Reynolds law's own ``log_c``.
"""
from __future__ import annotations

import abc
import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar, Protocol, runtime_checkable

import numpy as np

from ...constants import G

if TYPE_CHECKING:  # pragma: no cover
    from ..features import FallSamples
    from .model import Model

__all__ = ["Ablated", "Effect", "EffectSettings", "LocalEffect", "LocalState", "MultiStart",
           "Projected", "VarianceTested", "layer_index", "window_index"]


@dataclass(frozen=True)
class EffectSettings:
    """Fixed choices of the candidate effects (not fitted)."""

    g: float = G
    layer_m: float = 500.0          # vertical_air_motion layer depth (the w_profile grid)
    z_top_m: float = 15000.0        # top of the layer grid (set from the fitting data)
    re_ref: float = 2.0e5           # drag_vs_reynolds reference Reynolds number
    # the prior of vertical_air_motion's batch-mean w(z) (what a meteorologist knows; Matern-3/2
    # Gaussian process over the layer centres, docs/loop.md sec. 4): w = 0 at the sea surface,
    # its SD rising as 1 - exp(-z / w_prior_surface_m) to w_prior_sd_ms aloft, correlated over
    # w_prior_length_m in height. A drag error (a fall-speed factor, nonzero at the surface,
    # growing with V aloft) is then not absorbed by w layers when a drag effect is in the model.
    w_prior_sd_ms: float = 0.3      # m/s: one flight's mean w aloft (over F independent flights
    #                                 the batch mean has SD w_prior_sd_ms / sqrt(F))
    w_prior_flights: int = 1        # independent flights in the batch (set by the loop)
    w_prior_surface_m: float = 1000.0   # m: w vanishes at the surface, rising over this height
    w_prior_length_m: float = 1000.0    # m: correlation length of w in height (smoothness)
    w_prior_column_mean_sd_ms: float = 0.05  # m/s: the column mean of the batch-mean w
    w_prior_max_z: float = 3.0      # a fitted w whose column mean (or surface layer) is more
    #                                 than this many prior SDs from 0 is not accepted
    w_data_sd_ms: float | None = None   # m/s: SD of one sonde's layer-mean residual about the
    #                                 batch mean (the data's precision against the prior); None:
    #                                 estimated by the loop from its baseline residual (0.3 m/s
    #                                 where no loop sets it)
    transient_taus_s: tuple = (2.0, 8.0, 30.0)   # release_transient multi-start of tau
    transient_tau_max_s: float = 60.0  # upper bound of tau: a transient, not a height trend
    transient_t0_s: float = 0.0     # A is the transient at this time since release (set by the
    #                                 loop to the median first usable sample time)
    pendulum_band_hz: tuple = (0.1, 0.9)
    pendulum_window_s: float = 60.0
    pendulum_ridge: float = 1e-2    # ridge on the windowed amplitudes (fraction of the data)
    scatter_ridge: float = 1e-3     # ridge pulling q_s to 1 (fraction of the sonde's data)
    g_eff_min: float = 0.05         # g + z'' clipped at this fraction of g
    sonde_types: tuple = ()         # sonde types of the fitting data, most common first (set
    #                                 by the loop; drag_scale_by_type's reference is the first)
    group_by: str = "flight"        # drag_scale_by_group's grouping (features.GROUP_KEYS)
    sonde_groups: tuple = ()        # groups of the fitting data, most common first (set by the
    #                                 loop; the first is drag_scale_by_group's reference)
    sonde_group_counts: tuple = ()  # sondes per group, in the order of sonde_groups
    loss: str = "l2"                # l2 | huber: the fit's loss (huber: Huber's M-estimate)
    huber_k: float = 1.345          # Huber's threshold in robust SDs (1.4826 MAD) of the residual

    def n_layers(self) -> int:
        """Number of ``layer_m`` layers from the surface to ``z_top_m`` (at least 1)."""
        return max(1, int(np.ceil(self.z_top_m / self.layer_m)))

    def layer_edges(self) -> np.ndarray:
        """Edges (m) of the layer grid, ``n_layers() + 1`` of them."""
        return np.arange(self.n_layers() + 1) * self.layer_m


def layer_index(z, settings: EffectSettings) -> np.ndarray:
    """The layer of each height ``z`` (m) on the settings' grid, clipped into it."""
    return np.clip((np.asarray(z) // settings.layer_m).astype(int), 0, settings.n_layers() - 1)


def window_index(t, settings: EffectSettings) -> np.ndarray:
    """The pendulum window (``pendulum_window_s`` long, from release) of each time ``t`` (s)."""
    return np.floor(np.asarray(t) / settings.pendulum_window_s).astype(int)


class Effect(abc.ABC):
    """A candidate effect of the fall model (see the module docstring).

    Class attributes: ``name`` (the candidate's name in configs and reports), ``role``
    ('density', 'fall_speed', 'residual', 'variance' or 'noise': a noise effect changes the
    likelihood, not the mean, and is scored by it; a variance effect is a per-sonde departure
    from the shared model, scored by its :class:`VarianceTested` test on the fitting sondes,
    never by fitting itself to a held-out sonde), ``description``, ``local_kind`` (None, or a
    :class:`LocalEffect`'s 'factor' / 'additive') and ``steady`` (False for an effect that is
    not part of a new sonde's steady drag law); ``has_ablation`` (True: an :class:`Ablated`
    effect, the report always has ``<name>_ablation``)."""

    name: ClassVar[str]
    role: ClassVar[str]
    description: ClassVar[str]
    local_kind: ClassVar[str | None] = None
    steady: ClassVar[bool] = True
    has_ablation: ClassVar[bool] = False
    simpler: ClassVar[str | None] = None  # the nested effect with fewer parameters the
    #                                       backward step tries in its place
    ablation_label_key: ClassVar[str] = "variant"   # report keys of an ablation entry
    ablation_gain_key: ClassVar[str] = "score_gain_of_effect"

    @property
    def local(self) -> bool:
        """Whether the effect has per-sonde (local) parameters (a :class:`LocalEffect`)."""
        return self.local_kind is not None

    # ----------------------------------------------------------------- applicability
    def applicable(self, model: Model) -> tuple[bool, str]:
        """``(True, '')``, or ``(False, reason)`` when the effect cannot be added to ``model``."""
        if self.name in model.effects:
            return False, "already in the model"
        why = self.why_not(model)
        return (not why), why

    def why_not(self, model: Model) -> str:
        """Why the effect cannot be added to ``model`` (not already in it); '' when it can."""
        return ""

    def add_to(self, model: Model) -> None:
        """Switches the effect sets when it joins ``model`` (density source, noise model)."""

    def implausible(self, model: Model, S: FallSamples) -> str:
        """Why the effect's fitted values in ``model`` (fitted to ``S``) are not physical
        under what is known a priori ('' when they are): a model holding such values is not
        accepted, however well it fits (``vertical_air_motion``: a column-mean w of -1 m/s is a
        drag error in disguise, not air motion)."""
        return ""

    # ----------------------------------------------------------------- shared parameters
    def shared_names(self, model: Model) -> list[str]:
        """Names of the shared parameters (fitted on the fitting sondes)."""
        return []

    def init(self, model: Model) -> np.ndarray:
        """Initial values of the shared parameters."""
        return np.zeros(len(self.shared_names(model)))

    def bounds(self, model: Model) -> tuple[np.ndarray, np.ndarray]:
        """``(lower, upper)`` bounds of the shared parameters."""
        return np.zeros(0), np.zeros(0)

    def param_counts(self, model: Model, n_windows_per_sonde: float = 1.0) -> tuple[int, float]:
        """``(shared, local per sonde)`` parameters the effect adds (for parsimony)."""
        return len(self.shared_names(model)), 0.0

    def n_params(self, model: Model, n_sondes: int = 1, n_windows_per_sonde: float = 1.0
                 ) -> float:
        """Effective parameter count (for parsimony): shared + local per sonde x sondes."""
        a, b = self.param_counts(model, n_windows_per_sonde)
        return a + b * n_sondes

    # ----------------------------------------------------------------- prediction stages
    def gravity(self, model: Model, S: FallSamples, g_eff: np.ndarray) -> np.ndarray:
        """The effective gravity per sample, given the stage before (``g`` everywhere)."""
        return g_eff

    def log_k(self, model: Model, S: FallSamples, log_k: np.ndarray) -> np.ndarray:
        """``log(m / (CD A))`` per sample, given the stage before (the file's value)."""
        return log_k

    def drag_law(self, model: Model, S: FallSamples) -> dict:
        """Keyword arguments of ``dropjax.fall.fall_speed_from_log_k`` (the drag law)."""
        return {}

    def additive(self, model: Model, S: FallSamples) -> np.ndarray | None:
        """A shared additive term of the fall speed (m/s), or None."""
        return None

    # ----------------------------------------------------------------- report
    def shared_params_report(self, model: Model) -> dict:
        """The fitted shared parameters by name."""
        if self.name not in model.shared:
            return {}
        return {nm: float(v) for nm, v in zip(self.shared_names(model), model.shared[self.name])}

    @abc.abstractmethod
    def params_report(self, model: Model) -> dict:
        """Human-readable fitted parameters of the effect in ``model`` (JSON-ready)."""


@dataclass(frozen=True)
class LocalState:
    """The base of a :class:`LocalEffect`'s per-sonde values in ``model.local[name]``: a small
    frozen value (its arrays are copied with the model; a fit replaces the value or writes
    into arrays of a copy it owns)."""

    def copy(self) -> LocalState:
        """A copy whose arrays can be changed without touching this one."""
        return dataclasses.replace(self, **{
            f.name: np.array(v, float) for f in dataclasses.fields(self)
            if isinstance(v := getattr(self, f.name), np.ndarray)})


@runtime_checkable
class LocalEffect(Protocol):
    """Per-sonde (local) parameters, linear given the shared ones and solved per sonde in
    closed form (``loop.local``: the backfitting with the shared fit, and the held-out
    prediction). ``local_kind`` 'factor': a factor q_s on the drag fall speed (solved first);
    'additive': a term added to the fall speed. Implemented by ``sonde_drag_scatter`` and
    ``pendulum``."""

    name: str
    local_kind: str

    def prepare_fit(self, model: Model, S: FallSamples, refit: Callable) -> None:
        """Before a fit of ``model`` to ``S`` (``refit(m)`` fits another model to ``S``)."""

    def ensure_local(self, model: Model, S: FallSamples) -> None:
        """Grow the model's local values to cover the sondes of ``S``."""

    def local_ready(self, model: Model) -> bool:
        """Whether the local parameters can be fitted now."""

    def local_value(self, model: Model, S: FallSamples) -> np.ndarray | None:
        """Per sample: the factor (a 'factor' effect) or the additive term (m/s), or None."""

    def fit_local(self, model: Model, S: FallSamples, V, y, fit_mask, sondes):
        """Fit the local parameters on ``fit_mask`` (``sondes``: the sondes there) to ``y``,
        the measured fall speed minus every other term (a factor effect: the additive terms;
        an additive one: the factor times ``V`` too), in place; returns the fitted term (an
        additive effect) or None."""

    def finish_local_fit(self, model: Model, S: FallSamples, fit_mask, sondes) -> None:
        """After the local backfitting rounds (population values)."""

    def heldout_value(self, model: Model, S: FallSamples, V, add, base) -> np.ndarray | None:
        """The effect on held-out sondes, fitted on other samples of each than it scores (a
        factor: from the drag fall speed ``V`` and the shared terms ``add``; an additive term:
        from the residual of ``base``, the prediction so far)."""

    def to_new_sonde(self, model: Model, S: FallSamples) -> None:
        """Make ``model`` (a copy) predict sondes it has never seen (no local fit)."""

    def population_factor(self, model: Model) -> float | None:
        """The factor of a sonde never seen (a factor effect), or None."""


@runtime_checkable
class Projected(Protocol):
    """Shared parameters that enter linearly, projected out of the nonlinear fit."""

    def projector(self, model: Model, S: FallSamples):
        """An object with ``clear()`` (parameters to zero) and ``solve(c) -> (c_left,
        extra_rows)`` (the optimal parameters for the residual ``c`` set in the model; the
        remaining residual and ridge rows), so that the nonlinear fit runs without them
        (variable projection)."""


@runtime_checkable
class MultiStart(Protocol):
    """A nonlinear fit that is not convex in a parameter: more starting points."""

    def extra_starts(self, model: Model, x: np.ndarray) -> list[np.ndarray]:
        """More starting points of this effect's shared parameters (``x``: the first)."""


@runtime_checkable
class Ablated(Protocol):
    """An effect of the baseline, reported by what removing it costs."""

    def ablations(self, model: Model) -> dict[str, Callable]:
        """``{label: edit}``: each ``edit(m)`` removes the effect from a copy of a fitted model
        in a different way."""


@runtime_checkable
class VarianceTested(Protocol):
    """A 'variance' effect (a per-sonde departure from the shared model), scored by a test of
    its between-sonde variance on the fitting sondes."""

    def variance_test(self, model: Model, S: FallSamples) -> dict:
        """The test on ``S`` given ``model`` (fitted to ``S`` without it): a dict with ``z``
        (the estimate over its standard error) and ``explained_share`` (of the current
        residual's mean square)."""
