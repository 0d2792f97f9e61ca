"""Episode metrics exactly as habitat-lab's nav.py defines them.

l = geodesic start-goal distance, p = agent path length (sum of Euclidean displacements of real
positions; turning adds nothing), d = geodesic distance to the goal at the end.
"""
from __future__ import annotations


def spl(success: bool | float, l: float, p: float) -> float:
    """Success weighted by path length: S * l / max(p, l)."""
    return float(success) * l / max(p, l) if l > 0 else float(success)


def soft_spl(d: float, l: float, p: float) -> float:
    """SoftSPL: the binary success of SPL replaced by max(0, 1 - d / l)."""
    if l <= 0:
        return 1.0 if d <= 0 else 0.0
    return max(0.0, 1.0 - d / l) * l / max(p, l)


def summarize(metrics: list[dict]) -> dict:
    """Means over episodes of the scalar metrics (success rate, SPL, ...) plus the episode count."""
    keys = ("success", "spl", "soft_spl", "distance_to_goal", "path_length", "collisions", "steps")
    n = len(metrics)
    out = {k: (sum(float(m[k]) for m in metrics) / n if n else float("nan")) for k in keys}
    out["episodes"] = n
    return out
