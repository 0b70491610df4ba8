"""The low-level speed-tracking law: a target speed becomes an acceleration request.

A proportional law on the speed error with a feedforward, limited to the rates of
the chosen policy::

    u = clip(u_ff + k (v_target - v_ref), -brake, accel)

with k = ``control.tracking_gain`` [1/s].  Without a plan, u_ff = 0 and v_ref = v + a tau
(tau = vehicle.actuator_lag, the model's lag): the speed the car settles at if the
request is 0 from now on.  Under the lag model (v + a tau)' = u exactly, so the loop is
first order, x' = k (v_target - x), without the lag's overshoot whatever k is; with a
latency L it stays well damped for k L < 1/e, and the default k = 2 1/s (k L = 0.3
for L = 0.1 s plus half a period of sampling) makes any speed error above 1.5 m/s
saturate at the policy's rate: in SAFE mode the car changes speed between levels at
the nominal rates (paper section 2.2), then settles on the level without overshoot.
When the MPC's plan is available, u_ff = u_0 (its first input) and v_ref = v_mpc (the
speed that input reaches one period ahead): a target equal to v_mpc then gives exactly
u_0, so the Switch moves continuously between the MPC and the Safe Controller.
"""

from __future__ import annotations

from safeacc.core.numeric import FLOAT, Num, Ops, clip


def track(
    target: Num,
    reference: Num,
    feedforward: Num,
    gain: float,
    brake: float,
    accel: float,
    ops: Ops = FLOAT,
) -> Num:
    """Acceleration request [m/s^2] towards ``target`` [m/s].

    ``reference`` [m/s] is the speed that ``feedforward`` [m/s^2] reaches one period
    ahead (the current speed with no feedforward); ``gain`` [1/s]; ``brake`` and
    ``accel`` [m/s^2] are the positive rate limits.
    """
    return clip(feedforward + gain * (target - reference), -brake, accel, ops)
