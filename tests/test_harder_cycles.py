"""experiments/harder_cycles.py: the time-compressed training cycles and the table."""

from __future__ import annotations

import numpy as np
import pytest

from hev_gym.cycles import load_cycle
from hev_gym.experiments import harder_cycles


@pytest.mark.parametrize("factor", [1.1, 1.25, 2.0])
def test_a_compressed_cycle_is_the_same_route_driven_faster(factor):
    base = load_cycle("EUDC")
    fast = harder_cycles.compressed(base, factor)
    assert fast.duration_s == pytest.approx(base.duration_s / factor, abs=1.0)
    assert fast.max_speed_kmh == pytest.approx(factor * base.max_speed_kmh, rel=0.01)
    assert fast.distance_m == pytest.approx(base.distance_m, rel=0.01)
    # accelerations scale with factor squared (where the original is steady)
    assert np.max(np.abs(fast.accel_mps2)) == pytest.approx(
        factor**2 * np.max(np.abs(base.accel_mps2)), rel=0.15)


def test_factor_one_is_the_cycle_and_an_easier_one_is_refused():
    base = load_cycle("ECE-15")
    assert harder_cycles.compressed(base, 1.0) is base
    with pytest.raises(ValueError, match="factor must be >= 1"):
        harder_cycles.compressed(base, 0.9)


def test_the_table_has_a_row_per_cycle_and_factor(capsys):
    assert harder_cycles.main(["--cycles", "ECE-15", "--factors", "1,1.2"]) == 0
    out = capsys.readouterr().out
    assert "| default | aecms-split-cs | C-3 | ECE-15 | 1 |" in out
    assert "| default | aecms-split-cs | C-3 | ECE-15 | 1.2 |" in out
    assert "| default | aecms-split-cs | C-3 | 2 / 2 |" in out  # the summary


def test_reference_decelerations_and_the_feedback_centre(capsys):
    """--stop-decels drives each policy with the env's stop_decel_mps2 at each value and
    --feedback adds the equivalence-factor action's centre: with the gains of
    aecms-split-cs it ends where that controller does (the same rule, read from the
    observation's float32 values by the controller)."""
    table = harder_cycles.rows(["aecms-split-cs"], ["C-3"], ["EUDC"], [1.0], 16.0,
                               [0.8, 2.0], (3.0, 10.0, 100.0))
    assert [(r["stop_decel_mps2"], r["policy"]) for r in table] == [
        (0.8, "aecms-split-cs"), (0.8, "centre"), (2.0, "aecms-split-cs"), (2.0, "centre")]
    for d in (0.8, 2.0):
        a, c = (r["delta_soc"] for r in table if r["stop_decel_mps2"] == d)
        assert c == pytest.approx(a, abs=2e-3)
    # a harder reference stop counts less charge returned: EUDC ends higher
    assert table[2]["delta_soc"] > table[0]["delta_soc"] + 0.005
    assert harder_cycles.main(["--cycles", "ECE-15", "--factors", "1",
                               "--stop-decels", "1.5", "--feedback", "3,10,200"]) == 0
    out = capsys.readouterr().out
    assert "| 1.5 | centre | C-3 | ECE-15 | 1 |" in out and "| 1.5 | centre | C-3 | 1 / 1 |" in out


def test_a_bad_argument_is_one_line_and_exit_2(capsys):
    assert harder_cycles.main(["--cycles", "ECE-15", "--factors", "0.5"]) == 2
    assert capsys.readouterr().err.startswith("error: factor must be >= 1")
    assert harder_cycles.main(["--cycles", "NO-SUCH", "--factors", "1"]) == 2
    capsys.readouterr()
    assert harder_cycles.main(["--factors", "fast"]) == 2
    assert "--factors must be comma-separated numbers >= 1, got 'fast'" in capsys.readouterr().err
    assert harder_cycles.main(["--feedback", "3,10"]) == 2
    assert "--feedback must be s0,kp,kp_end" in capsys.readouterr().err
    assert harder_cycles.main(["--cycles", "ECE-15", "--factors", "1",
                               "--stop-decels", "0"]) == 2
    assert "stop_decel_mps2 must be in" in capsys.readouterr().err


def test_comma_lists_of_the_scripts(capsys):
    """Both study scripts read their comma-separated options with one rule
    (hev_gym.params.comma_list / comma_numbers): items stripped, an empty one beside others
    refused (a typo), a non-number refused with the option's list in the message."""
    from hev_gym.errors import ParameterError
    from hev_gym.experiments import tune_aecms_split
    from hev_gym.params import comma_list, comma_numbers

    assert comma_list(" C-3 ,P-4 ") == ["C-3", "P-4"]
    assert comma_list("") == comma_list(" , ") == []  # nothing given: each command says what
    with pytest.raises(ParameterError, match="item 2 of the comma-separated list ' C-3, ,P-4' "
                                             "is empty"):
        comma_list(" C-3, ,P-4")
    assert comma_numbers("--x", "1, 2.5") == [1.0, 2.5]
    with pytest.raises(ParameterError, match="--x must be comma-separated numbers, got '1,'"):
        comma_numbers("--x", "1,")
    assert tune_aecms_split._floats("2.6, 3") == (2.6, 3.0)
    with pytest.raises(SystemExit) as exc:
        tune_aecms_split.main(["--s0", "2.6,high"])
    assert exc.value.code == 2
    assert "comma-separated numbers, got '2.6,high'" in capsys.readouterr().err
