"""The obstacle's prediction (``eq:pred``), written once: the MPC's objective and its Gauss–Newton model, the
look-ahead supervisor, the GP's encounter features (numpy and JAX) and the IPOPT reference (CasADi) all call
:func:`obstacle_at`. Plain arithmetic on slices, so any of those array types works; imports nothing."""

from __future__ import annotations

from typing import Any


def obstacle_at(obstacle: Any, t: Any) -> Any:
    """The obstacle's position ``t`` seconds ahead at constant velocity, ``p + t v``: ``obstacle`` its
    ``(x, y, vx, vy)`` (4,), ``t`` a scalar (→ (2,)) or a column of times (K, 1) (→ (K, 2)). The MPC and the
    supervisor add the delay δ to ``t``."""
    return obstacle[:2] + t * obstacle[2:4]
