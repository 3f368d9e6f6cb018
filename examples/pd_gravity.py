"""A PD controller with feed-forward of the model and of the object's weight: a user block for our loop.

T = m q_d'' + c q_d' - kp e - kd e' + D(q) F_d,   e = q - q_d,   D(q) = J(q)^T rows delta (-sin q_i, cos q_i)

F_d is the force the coordinator (force distribution) wants each arm to exert on the object,
so D(q) F_d carries the object's weight; m, c are the nominal model (10) of the scenario.
Run it: tentacle-cosim run examples/pd_gravity.toml --out results-pd
"""

import numpy as np

from controllers.block import Block, arm_signals


class PdGravity(Block):
    name = "controller"

    def __init__(self, context, kp: float = 5.0, kd: float = 0.5) -> None:
        k, n = context.n_arms, context.n_segments
        self.shape, self.delta = (k, n), context.delta
        self.m, self.c, self.kp, self.kd = context.m, context.c, float(kp), float(kd)
        fields = ("q", "dq", "q_d", "dq_d", "ddq_d")
        self.inputs = sum((arm_signals(f, k, n) for f in fields), ()) + tuple(
            f"arm{j}.F_d.{a}" for j in range(1, k + 1) for a in ("x", "z"))
        self.outputs = arm_signals("T", k, n)
        self.units = dict.fromkeys(self.outputs, "N.m")

    def step(self, t: float, u: np.ndarray) -> np.ndarray:
        k, n = self.shape
        q, dq, q_d, dq_d, ddq_d = u[: 5 * k * n].reshape(5, k, n)
        fx, fz = u[5 * k * n:].reshape(k, 2).T[:, :, None]
        e, de = q - q_d, dq - dq_d
        load = self.delta * (-np.sin(q) * fx + np.cos(q) * fz)
        return (self.m * ddq_d + self.c * dq_d - self.kp * e - self.kd * de + load).ravel()
