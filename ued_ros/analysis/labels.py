"""Names and orders of the paper's algorithms, environments and tables (display labels)."""

from __future__ import annotations

from typing import Iterable, Sequence


PAPER_ALGOS: tuple[str, ...] = ('dr', 'plr', 'plr_robust', 'accel', 'paired', 'repaired',
                                'clutr')
"""Row order of the paper's tables."""
ALGO_LABELS: dict[str, str] = {'dr': 'DR', 'plr': 'PLR', 'plr_robust': 'PLR⊥', 'accel': 'ACCEL',
                               'paired': 'PAIRED', 'repaired': 'REPAIRED', 'clutr': 'CLUTR',
                               'sfl': 'SFL'}
REGRET_BASED: tuple[str, ...] = ('plr', 'plr_robust', 'accel', 'paired', 'repaired', 'clutr')
"""The curricula that choose levels by a regret estimate (the PLR family: positive value loss
or MaxMC; the PAIRED family: antagonist minus protagonist return). SFL's claim (Rutherford et
al. 2024: better worst-case / CVaR than regret-based curricula) is checked against these."""
PAPER_ENVS: tuple[str, ...] = ('HalfCheetah-v5', 'Ant-v5', 'Swimmer-v5', 'Hopper-v5',
                               'Walker2d-v5', 'Humanoid-v5')
"""Column order of the paper's tables."""
ENV_LABELS: dict[str, str] = {'HalfCheetah-v5': 'Cheet', 'Ant-v5': 'Ant', 'Swimmer-v5': 'Swim',
                              'Hopper-v5': 'Hop', 'Walker2d-v5': 'Walk', 'Humanoid-v5': 'Hum'}
TABLE_LEVELS: tuple[str, ...] = ('default', 'level1', 'level2', 'level3')
"""The tables: the unmodified env and the transfer levels of Table 3 (Tables 4, 5, 6)."""
PAPER_TABLE = {'level1': 4, 'level2': 5, 'level3': 6}


def algo_label(algo: str) -> str:
    """Display name of an algorithm (paper spelling); a row trained on another level space
    keeps its suffix (``dr@sim2real`` -> ``DR @sim2real``, see :func:`space_rows`)."""
    base, at, space = algo.partition('@')
    return ALGO_LABELS.get(base, base) + (f' @{space}' if at else '')


def env_label(env: str) -> str:
    """Short column name of an environment (paper abbreviation)."""
    return ENV_LABELS.get(env, env.removesuffix('-v5'))


def _order(names: Iterable[str], canonical: Sequence[str]) -> tuple[str, ...]:
    """``names`` in ``canonical`` order; ``algo@space`` rows right after their algorithm."""
    rank = {n: i for i, n in enumerate(canonical)}

    def key(n: str) -> tuple[int, str, str]:
        base, _, space = n.partition('@')
        return (rank.get(base, len(rank)), base if base not in rank else '', space)

    return tuple(sorted(set(names), key=key))
