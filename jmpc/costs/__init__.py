"""Objectives: pure differentiable cost terms, combinators and task transformers (thesis 4.2.2, 6.2).

Example::

    from jmpc import costs
    tt = costs.quad_transformer(Q=[10, 1, 1, 1], F=[10, 1, 1, 1], R=[0.01])
    p = tt.params(task, None)            # {"goal": ..., "quad": {...}}
    L = costs.horizon_cost(tt.cost, p, xs, us)
"""
from jmpc.costs.base import Cost, CostTraits, TaskTransformer, add, horizon_cost, scale, stack_params
from jmpc.costs.bounds import bound_params, bound_penalty, log_barrier
from jmpc.costs.gaussreg import gaussian_reg, gaussian_reg_params
from jmpc.costs.objectives import (quad_gaussreg_space, quad_config, quad_gaussreg_transformer, quad_space, quad_transformer,
                                   objective_component, selected_quad_component)
from jmpc.costs.quadratic import quadratic, quadratic_params

__all__ = [
    "Cost", "CostTraits", "TaskTransformer", "add", "horizon_cost", "scale", "stack_params",
    "bound_params", "bound_penalty", "log_barrier", "gaussian_reg", "gaussian_reg_params",
    "quad_config", "quad_gaussreg_space", "quad_gaussreg_transformer", "quad_space", "quad_transformer", "objective_component", "selected_quad_component",
    "quadratic", "quadratic_params",
]
