"""The bags of a run directory: a free path for a (re)started recorder, repair of the
unfinished ones a killed recorder left."""

from __future__ import annotations

import pathlib

__all__ = ['repair_bags']

def _free_bag_path(run: pathlib.Path) -> pathlib.Path:
    """``run/bag``, else the first free ``run/bag_<k>`` (a restarted or resumed recorder)."""
    bag = run / 'bag'
    k = 1
    while bag.exists() or bag.with_name(bag.name + '.repairing').exists():
        bag = run / f'bag_{k}'
        k += 1
    return bag


def repair_bags(run: pathlib.Path, out=None) -> list:
    """Repair every unfinished bag of ``run`` (its recorder was killed); return the reports."""
    from ued_ros.bag import bag_dirs, is_unfinished, repair_bag

    reports = []
    for bag in bag_dirs(run):
        if is_unfinished(bag):
            try:
                r = repair_bag(bag)
            except Exception as exc:  # noqa: BLE001 - a bad bag must not stop the run
                if out is not None:
                    print(f'bag {bag}: repair failed: {exc}', file=out)
                continue
            reports.append(r)
            if out is not None:
                print(f'bag {bag}: unfinished (recorder killed); repaired, {r.messages} '
                      'messages kept', file=out, flush=True)
    return reports
