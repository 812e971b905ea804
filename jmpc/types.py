"""Shared type aliases and the core pytrees: System, Dataset, Task, Metric.

Shapes are named once here: ``n`` states, ``m`` controls, ``N`` trajectories, ``T`` steps.
"""
from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

Array = jax.Array
PRNGKey = jax.Array
Params = Any  # any pytree of arrays

# A plant or Markov model step: step(params, x (n,), u (m,)) -> x_next (n,)
StepFn = Callable[[Params, Array, Array], Array]


class System(NamedTuple):
    """What is controlled: names of the state and control dimensions and the sample time.

    Attributes:
      state_names: tuple of n names.
      control_names: tuple of m names.
      dt: sample time in seconds.
    """

    state_names: tuple[str, ...]
    control_names: tuple[str, ...]
    dt: float

    @property
    def n(self) -> int:
        return len(self.state_names)

    @property
    def m(self) -> int:
        return len(self.control_names)


class Metric(NamedTuple):
    """A performance metric J(xs, us, goal) -> scalar; lower is better.

    ``fn(xs (T+1, n), us (T, m), goal (n,)) -> ()`` is pure and vmappable; ``kind`` and
    ``spec`` describe it for saving (JSON-able).
    """

    kind: str
    fn: Callable[[Array, Array, Array], Array]
    spec: dict


class Task(NamedTuple):
    """A control task: metric, bounds, initial states, horizon, goal and other properties.

    Attributes:
      name: task name.
      system: the System it is defined on.
      metric: the Metric J.
      u_min, u_max: (m,) control bounds.
      x_min, x_max: (n,) state bounds (``±inf`` where unbounded).
      init_states: (K, n) initial states; J is summed/aggregated over them.
      steps: number of closed-loop steps (T); J sees T+1 states.
      goal: (n,) goal state (the ``goal`` task property).
      props: other task properties (JSON-able dict).
    """

    name: str
    system: System
    metric: Metric
    u_min: np.ndarray
    u_max: np.ndarray
    x_min: np.ndarray
    x_max: np.ndarray
    init_states: np.ndarray
    steps: int
    goal: np.ndarray
    props: dict

    def score(self, xs: Array, us: Array) -> Array:
        """J of one trajectory (xs (T+1, n), us (T, m))."""
        return self.metric.fn(xs, us, jnp.asarray(self.goal))


class Plant(NamedTuple):
    """True dynamics of a benchmark: ``step(params, x (n,), u (m,)) -> x_next (n,)``.

    ``params`` holds every physical constant and ``dt`` as arrays, so a plant can be
    vmapped over perturbed parameters.
    """

    step: StepFn
    params: Params


class Component(NamedTuple):
    """A tunable component: its ConfigSpace and a builder, exported by its module as ``COMPONENT``.

    The tuner's catalog (:mod:`jmpc.tune`) collects these; component modules import nothing above
    them. Hyperparameter names equal the factory's keyword arguments (thesis Table 4.1).

    Attributes:
      kind: ``"model"``, ``"objective"`` or ``"optimizer"``.
      name: class name in the joint space (``"mlp"``, ``"quad"``, ``"ilqr"``).
      space: ``space(system) -> ConfigSpace.ConfigurationSpace``.
      build: ``build(config, system)`` with ``config`` this component's active hyperparameters:
        model -> :class:`~jmpc.sysid.base.Model`; objective -> :class:`~jmpc.costs.base.TaskTransformer`;
        optimizer -> ``(Solver, traced solver params)``. Configurations with equal ``static``
        values must return the *same* function objects, so compiled programs are shared.
      meta: ``ModelTraits`` | ``CostTraits`` | ``Requirements`` (compatibility in the joint space).
      static: names of the hyperparameters that fix the compiled structure (shapes, branches);
        every other hyperparameter is a traced number or only changes the fit.
      padded_by: ``{static name: padded maximum}`` (optional): the static hyperparameter is traced
        data, and no part of the structure, where the configuration declares that maximum nonzero
        (e.g. SINDy's ``usetrigbasis`` under ``trigfreq_max``). A size ``w`` (or ``w1``, ``w2``, ...)
        under ``w_max`` needs no entry.
      program_as: ``(hp, class name)`` (optional): where the configuration declares ``hp``
        nonzero, this component builds the other class's program (it is a special case of it,
        e.g. the quadratic objective as quadratic + Gaussian regularisation at weight 0), so the
        two share one structure key and one compiled program.
      applies: ``applies(system) -> bool`` (optional): whether the component suits that system
        (e.g. an objective written for one robot's state); where it does not, the joint space
        leaves it out unless it is named.
      unpadded: ``unpadded(config) -> config`` (optional, models): the unpadded configuration that
        fits the same model as this padded one, to rounding (its declared maxima replaced, e.g.
        by an MLP's ``init_width``), for a run whose structure is fixed (the focus phase); its
        parameters may have other shapes. None: the model keeps its maxima there.
    """

    kind: str
    name: str
    space: Callable[[Any], Any]
    build: Callable[..., Any]
    meta: Any = None
    static: tuple = ()
    padded_by: Any = None   # Mapping[str, str] | None
    program_as: Any = None  # tuple[str, str] | None
    applies: Any = None     # Callable[[System], bool] | None
    unpadded: Any = None    # Callable[[dict], dict] | None


class Controller(NamedTuple):
    """A receding-horizon controller as a pure function pair.

    ``init(x0 (n,), params, key) -> state`` and ``step(state, x (n,), params) -> (u (m,), state, info)``;
    ``params`` is a pytree of traced numbers (model parameters, cost weights, goal, bounds, ...).
    """

    init: Callable[[Array, Params, PRNGKey], Any]
    step: Callable[[Any, Array, Params], tuple[Array, Any, dict]]
