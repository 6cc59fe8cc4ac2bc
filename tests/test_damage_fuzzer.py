"""The damage fuzzer (:mod:`tests.damage`): random damage of every kind to a complete cache of
every kind of store; for each draw ``verify`` finds it and the same runs answer bit-identically
(or refuse with one line naming the store, then answer bit-identically). Short here (each
kind twice), long under ``-m soak`` (``python -m tests.damage --draws N`` prints the table)."""

from __future__ import annotations

import pytest

from tests import damage

CI_DRAWS = damage.draws(2 * len(damage.KINDS), seed=7)


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    with damage.quiet():
        return damage.build(tmp_path_factory.mktemp("clean"), damage.RUNS)


@pytest.mark.parametrize(("kind", "seed", "killed"), CI_DRAWS,
                         ids=[f"{k}-{s}{'-killed' if c else ''}" for k, s, c in CI_DRAWS])
def test_a_random_damage_is_found_and_never_changes_a_result(clean, tmp_path, kind, seed,
                                                             killed):
    with damage.quiet():
        found = damage.draw(clean, kind, seed, tmp_path, killed)
    assert found.ok, (found.damage, found.killed, found.verify_found, found.answer)


@pytest.mark.soak  # about ten minutes: pytest -m soak
def test_the_long_fuzz_with_the_optimization(capsys):
    lines: list[str] = []
    code = damage.main(["--draws", "180", "--seed", "3", "--optimize"], report=lines.append)
    with capsys.disabled():
        print("\n".join(lines))
    assert code == 0, "\n".join(lines)
