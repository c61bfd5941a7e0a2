"""The rules that decide whether a variant B may replace A, read by ``scripts/learning_check.py``.

Two return rules, over the difference ``B - A`` of the groups' means and its 95% bootstrap
interval ``[low, high]`` (:func:`idsrl.experiments.stats.bootstrap_mean_difference`):

- ``equivalent`` (issue 11, float32 against bfloat16): the interval includes 0 and B's mean is
  not more than 10% below A's. A B that is clearly *better* fails it: it asks "the same?".
- ``no-worse`` (issue 25, a remedy against today's ``ids``): the interval reaches 0 or above
  (``high >= 0``: the data do not show B worse) and B's mean is not more than 10% below A's.
  A B that is clearly better passes.

"Not more than 10% below" is ``mean_b >= mean_a - 0.1 * |mean_a|``, which reads the same for
negative returns (MountainCar's action cost) as for positive ones.

And one bound the return rules cannot see (issue 25's dense Hopper: members apart's returns no
worse at 50K while its critics ran away, final ``q_mean`` 14x ids's): :func:`q_bound_passes`,
B's final ``q_mean`` within ``max_ratio`` times A's in magnitude.
"""

from __future__ import annotations

RULES = ("equivalent", "no-worse")
"""The return rules :func:`rule_passes` knows."""

SHORTFALL = 0.1
"""How far below A's mean B's may be, as a share of ``|mean_a|``, under either rule."""


def within_shortfall(mean_a: float, mean_b: float, shortfall: float = SHORTFALL) -> bool:
    """Whether ``mean_b`` is at most ``shortfall * |mean_a|`` below ``mean_a``."""
    return mean_b >= mean_a - shortfall * abs(mean_a)


def rule_passes(rule: str, mean_a: float, mean_b: float, low: float, high: float) -> bool:
    """Whether one return statistic passes ``rule``, given the groups' means and the 95%
    interval ``[low, high]`` of ``mean_b - mean_a``."""
    if rule not in RULES:
        raise ValueError(f"unknown rule {rule!r}; known: {', '.join(RULES)}")
    if low > high:
        raise ValueError(f"the interval [{low}, {high}] has low above high")
    inside = low <= 0 <= high if rule == "equivalent" else high >= 0
    return inside and within_shortfall(mean_a, mean_b)


def q_bound_passes(q_a: float, q_b: float, max_ratio: float) -> bool:
    """Whether B's mean final ``q_mean`` is within ``max_ratio`` times A's, in magnitude
    (``|q_b| <= max_ratio * |q_a|``): a critic that runs away fails it whatever its returns."""
    if max_ratio < 1:
        raise ValueError(f"max_ratio must be >= 1, got {max_ratio}")
    return abs(q_b) <= max_ratio * abs(q_a)


def rule_description(rule: str, label_a: str, label_b: str) -> str:
    """One line saying what ``rule`` asks of B against A."""
    if rule not in RULES:
        raise ValueError(f"unknown rule {rule!r}; known: {', '.join(RULES)}")
    inside = "includes 0" if rule == "equivalent" else "reaches 0 or above"
    return (f"rule '{rule}' ({label_b} may replace {label_a}: the 95% interval of "
            f"{label_b} − {label_a} {inside} and {label_b} is not more than 10% below "
            f"{label_a}, for both return statistics)")  # fmt: skip
