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


def test_performance_page_is_generated_from_the_bench_files(tmp_path):
    spec = importlib.util.spec_from_file_location('perf_doc', REPO / 'bench' / 'perf_doc.py')
    doc = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(doc)
    out = tmp_path / 'PERFORMANCE.md'
    assert doc.main(['--out', str(out)]) == 0
    assert out.read_text() == _read('docs/PERFORMANCE.md'), \
        'docs/PERFORMANCE.md is stale: .venv/bin/python bench/perf_doc.py'
    # The target rows are the bench JSON's figures (the example: update / roofline).
    res = json.loads(doc._newest('*.json', 'breakdown').read_text())
    assert f'| {res["targets"]["update_vs_roofline"]["value"]:.2f} |' in out.read_text()
