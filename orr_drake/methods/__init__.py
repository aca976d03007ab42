"""Methods: factories that wire controller blocks and a policy into one navigation method.

Each module holds the factories of one family (``classical``, ``orr`` / ``orr_raw`` /
``no_orr`` / ``ppo``, ``dqn_slam``, ``orca``, ``goal_seeker``); ``registry`` names them and
loads a module only when its method is built, so importing this package imports no torch.
"""

from orr_drake.methods.registry import (
    MethodFactory,
    learned_method_names,
    method_description,
    method_factory,
    method_names,
    register_method,
)

__all__ = ["MethodFactory", "learned_method_names", "method_description", "method_factory", "method_names",
           "register_method"]
