"""The README is a front door and the docs pages behind it hold: the two fresh-machine commands
as CI runs them, links that lead somewhere, an example on top of every page, and the results
index generated from the files under results/."""

from __future__ import annotations

import importlib.util
import json
import pathlib
import re

import pytest

REPO = pathlib.Path(__file__).resolve().parents[2]
TRAIN = 'bash scripts/setup.sh && .venv/bin/ued-ros train --env Hopper-v5 --algo dr --steps 20000'
TEST = 'bash scripts/setup.sh && .venv/bin/python -m pytest'
PAGES = ('CURRICULA', 'TRAINING', 'SIM2REAL', 'SCALING', 'RESULTS', 'PARAMETERS', 'RELIABILITY',
         'ARCHITECTURE')
"""One page per concern (curricula and levels, training and scales, sim-to-real and deploy,
scaling out, results and reports, parameters, reliability, architecture)."""


def _read(rel: str) -> str:
    return (REPO / rel).read_text(encoding='utf-8')


def _bash_blocks(text: str) -> list[list[str]]:
    return [b.strip().splitlines() for b in re.findall(r'```bash\n(.*?)```', text, re.S)]


def test_readme_is_short_and_has_the_two_commands_as_ci_runs_them():
    readme = _read('README.md')
    assert len(readme.splitlines()) <= 150
    blocks = _bash_blocks(readme)
    assert [TRAIN] in blocks and [TEST] in blocks
    ci = [ln for ln in _read('.ci/run').splitlines() if ln and not ln.startswith(('#', 'set ',
                                                                                  'cd '))]
    assert ci == [TEST]


@pytest.mark.parametrize('page', ['README.md', *(f'docs/{p}.md' for p in PAGES)])
def test_relative_links_lead_to_files(page):
    text = _read(page)
    base = (REPO / page).parent
    links = [t.split('#', 1)[0] for t in re.findall(r'\]\(([^)\s]+)\)', text)
             if not re.match(r'[a-z]+:', t) and not t.startswith('#')]
    missing = [t for t in links if t and not (base / t).exists()]
    assert not missing, f'{page} links to missing files: {missing}'


@pytest.mark.parametrize('page', PAGES)
def test_every_docs_page_starts_with_an_example(page):
    head = '\n'.join(_read(f'docs/{page}.md').splitlines()[:12])
    assert re.search(r'```(bash|console)?\n.*\S.*\n```', head, re.S), \
        f'docs/{page}.md: no example in its first 12 lines'


def test_readme_links_every_docs_page():
    readme = _read('README.md')
    assert [p for p in PAGES if f'(docs/{p}.md)' not in readme] == []


def test_results_index_is_generated_from_the_results_files():
    spec = importlib.util.spec_from_file_location('gen_results_index',
                                                  REPO / 'scripts' / 'gen_results_index.py')
    gen = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gen)
    page = _read('docs/RESULTS.md')
    assert gen.render(page) == page, 'docs/RESULTS.md is stale: python scripts/gen_results_index.py'
    # The index holds what runs.csv says (the example the issue gave: DR's mean run time).
    rows = [r for r in gen._runs(REPO / 'results' / 'study_hopper') if r['algo'] == 'dr']
    mean = sum(float(r['seconds']) for r in rows) / len(rows) / 60.0
    assert f'dr {mean:.1f}' in page
    with pytest.raises(ValueError, match='markers'):
        gen.render('no markers here')


def _perf_doc():
    spec = importlib.util.spec_from_file_location('perf_doc', REPO / 'bench' / 'perf_doc.py')
    doc = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(doc)
    return doc


def test_performance_page_is_generated_from_the_bench_files(tmp_path):
    doc = _perf_doc()
    out = tmp_path / 'PERFORMANCE.md'
    assert doc.main(['--out', str(out)]) == 0
    assert out.read_text() == _read('docs/PERFORMANCE.md'), \
        'docs/PERFORMANCE.md is stale: .venv/bin/python bench/perf_doc.py'
    # The target rows are the bench JSON's figures (the example: update / roofline).
    res = json.loads(doc._newest('*.json', 'breakdown').read_text())
    assert f'| {res["targets"]["update_vs_roofline"]["value"]:.2f} |' in out.read_text()


def test_performance_limits_table_adds_the_arithmetic_to_the_gemms():
    # One env, figures chosen to be computed by hand: roofline 10 ms at 100 GFLOP/s.
    parts = {'critic Adam step': 0.2, 'actor Adam step': 0.1, 'alpha Adam step': 0.0,
             'target critics Polyak update': 0.2, 'replay sampling': 5.0}
    res = {'roofline': {'envs': {'E': {
        'roofline_ms': 10.0, 'update_vs_roofline': 1.5, 'gemm_sum_ms': 11.0,
        'matmul_gflops': 100.0, 'breakdown_ms': {'activation_sized_elementwise': 0.5},
        # a thin shape (6 rows) called twice at 0.05 ms, and a square one (not thin)
        'gemm_shapes_ms': [[[1, 256, 6, 256, False, False], 2, 0.05],
                           [[1, 256, 256, 256, False, False], 1, 0.5]]}}},
        'breakdown': {'configs': {'E_x1': {'update': {'parts': {
            k: {'cpu_ms': v} for k, v in parts.items()}}}}},
        'train': {'E': {'rounds': [
            {'graph': {'steps_per_s': 100.0, 'update_ms_last': 9.0},
             'sb3': {'steps_per_s': 50.0}}]}}}
    row = [r for r in _perf_doc().limits(res).splitlines() if r.startswith('| E |')]
    # GEMMs 11 / 10; thin 2 x 0.05 ms against 2 x (2 * 256 * 6 * 256) FLOP at 1e8 FLOP/ms;
    # (11 + 0.5 + 0.2 + 0.1 + 0.2) / 10 (replay sampling is not arithmetic); the round
    # without its update 1000 / 100 - 9 = 1 ms; 1000 / (1 + 1.15 * 10) = 80 steps/s, / 50.
    assert row == ['| E | 10.00 | 1.50 | 1.10 | 0.10 / 0.02 | 1.20 | 1.00 | 80.00 | 1.60 |']


def test_performance_quiet_machine_reads_the_targets_sections():
    doc = _perf_doc()
    rounds = [{'load_before': [1.2, 1.0, 1.0], 'load_after': [1.6, 1.0, 1.0]}]
    res = {'load_start': [0.5, 0.5, 0.5], 'load_end': [3.0, 2.0, 1.0],
           'train': {'E': {'rounds': rounds}}, 'breakdown': {'load_before': [0.9]}}
    assert doc._max_load(res) == 3.0  # no simulators section: the end counts
    # The simulators section runs last with K simulators beside the policy: its own load
    # at the end is not other work during the training rounds.
    assert doc._max_load({**res, 'simulators': {'rounds': []}}) == 1.6
    merged = {'parts': [{**res, 'simulators': {'rounds': []}}, {'load_start': [2.5]}]}
    assert doc._max_load(merged) == 2.5
