"""Bad case files: one test per class of bad input, each through ``hybrid check`` (exit code 2,
a message naming the file, the key and, for CSV profiles, the line) and nothing written."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st

from hybrid.cases import CaseError, load_case
from hybrid.cases.errors import key_path
from hybrid.cases.profiles import Profiles
from hybrid.cli.check import check
from hybrid.cli.errors import EXIT_BAD_INPUT
from hybrid.cli.solve import solve

STEPS = 4

VALID = """\
name = "tiny"
description = "four quarter hours on ieee33"

[feeder]
source = "ieee33"

[horizon]
steps = 4
step_minutes = 15

[prices]
profile = "prices.csv"

[base_load]
profile = "load.csv"

[[ensembles]]
name = "ac"
buses = [5, 17]
n_devices = 30

[ensembles.chain.tcl]
rated_power_kw = 5.6

[limits]
v_min_pu = 0.90
v_max_pu = 1.05
"""

PRICES = "# a comment line\nstep,price_per_mwh\n1,40\n2,45.5\n3,60\n4,52\n"
LOAD = "step,shape\n1,0.6\n2,0.7\n3,0.8\n4,0.75\n"


def write_case(folder: Path, text: str = VALID, prices: str = PRICES, load: str = LOAD,
               extra: dict[str, str] | None = None) -> Path:
    (folder / "prices.csv").write_text(prices)
    (folder / "load.csv").write_text(load)
    for name, content in (extra or {}).items():
        (folder / name).write_text(content)
    path = folder / "tiny.toml"
    path.write_text(text)
    return path


def replace(text: str, old: str, new: str) -> str:
    assert old in text, old
    return text.replace(old, new, 1)


def run_check(path: Path, *args: str):
    """``hybrid check`` on ``path``: the result, after asserting that nothing was written.

    Bad input is also given to ``hybrid solve``, which must fail the same way (exit 2, the same
    message) without leaving a results folder or a temporary one behind.
    """
    before = sorted(p.name for p in path.parent.iterdir())
    result = CliRunner().invoke(check, [str(path), *args])
    assert sorted(p.name for p in path.parent.iterdir()) == before
    if result.exit_code == EXIT_BAD_INPUT:
        out = path.parent / "results"
        settings = [a for pair in zip(args, args[1:]) if pair[0] == "--set" for a in pair]
        solved = CliRunner().invoke(solve, [str(path), "--out", str(out), "--quiet", *settings])
        assert solved.exit_code == EXIT_BAD_INPUT, solved.output
        assert result.output.splitlines()[0] in solved.output
        assert sorted(p.name for p in path.parent.iterdir()) == before
    return result


def assert_bad_input(result, *fragments: str) -> str:
    """Exit code 2, the message on stderr (not a traceback), every fragment in it."""
    assert result.exit_code == EXIT_BAD_INPUT, (result.exit_code, result.output, result.exception)
    message = result.stderr
    assert message.startswith("error: "), message
    assert "Traceback" not in message and "pydantic" not in message.lower(), message
    for fragment in fragments:
        assert fragment in message, (fragment, message)
    return message


def test_the_valid_case_passes(tmp_path):
    path = write_case(tmp_path)
    result = run_check(path)
    assert result.exit_code == 0, result.output + result.stderr
    assert "tiny" in result.output and "Case is valid" in result.output
    assert run_check(path, "--quiet").output == ""


def test_unknown_keys(tmp_path):
    path = write_case(tmp_path, replace(VALID, "v_min_pu = 0.90", "v_mn_pu = 0.90"))
    assert_bad_input(run_check(path), "tiny.toml", "limits.v_mn_pu", "unknown key",
                     "did you mean 'v_min_pu'")
    path = write_case(tmp_path, VALID + "\ncolour = 'blue'\n")
    assert_bad_input(run_check(path), "tiny.toml", "colour: unknown key")
    path = write_case(tmp_path, replace(VALID, "rated_power_kw = 5.6", "rated_power = 5.6"))
    assert_bad_input(run_check(path), "ensembles[0].chain.tcl.rated_power",
                     "did you mean 'rated_power_kw'")


@pytest.mark.parametrize(("old", "new", "key", "expected"), [
    ("steps = 4", 'steps = "4"', "horizon.steps", "expected an integer, got '4' (a string)"),
    ("step_minutes = 15", "step_minutes = true", "horizon.step_minutes", "expected a number"),
    ('source = "ieee33"', "source = 33", "feeder.source", "expected a string"),
    ("n_devices = 30", 'n_devices = "thirty"', "ensembles[0].n_devices", "'thirty'"),
    ("buses = [5, 17]", 'buses = "all"', "ensembles[0].buses", "'all-loaded'"),
    ("v_min_pu = 0.90", "v_min_pu = [0.9]", "limits.v_min_pu", "expected a number"),
])
def test_wrong_types(tmp_path, old, new, key, expected):
    path = write_case(tmp_path, replace(VALID, old, new))
    assert_bad_input(run_check(path), "tiny.toml", f"{key}: ", expected)


def test_a_horizon_too_long_for_memory_is_bad_input(tmp_path):
    """``horizon.steps = 10**30`` (a fuzz draw once crashed numpy's array creation on it):
    exit 2 naming the key and the bound, before any profile is built."""
    path = write_case(tmp_path, replace(VALID, "steps = 4", f"steps = {10**30}"))
    assert_bad_input(run_check(path), "tiny.toml", "horizon.steps: ", "<= 1e+07")


def test_toml_syntax_and_missing_file(tmp_path):
    path = write_case(tmp_path, VALID + "\n[limits\n")
    assert_bad_input(run_check(path), "tiny.toml", "not valid TOML", "line")
    assert_bad_input(run_check(tmp_path / "nowhere.toml"), "nowhere.toml", "not found")


def test_missing_required_keys(tmp_path):
    path = write_case(tmp_path, replace(VALID, "step_minutes = 15\n", ""))
    assert_bad_input(run_check(path), "horizon.step_minutes: required key is missing")
    path = write_case(tmp_path, replace(VALID, '[prices]\nprofile = "prices.csv"\n', ""))
    assert_bad_input(run_check(path), "price mode needs a [prices] table")


@pytest.mark.parametrize("rows", [3, 5])
def test_profiles_of_the_wrong_length(tmp_path, rows):
    prices = "step,price_per_mwh\n" + "".join(f"{k},50\n" for k in range(1, rows + 1))
    path = write_case(tmp_path, prices=prices)
    assert_bad_input(run_check(path), "tiny.toml", "prices.profile", "prices.csv",
                     f"{rows} data rows, expected {STEPS}", "horizon.steps")


def test_window_is_checked_against_the_horizon(tmp_path):
    path = write_case(tmp_path, replace(VALID, "step_minutes = 15", "step_minutes = 15\n"
                                                                   "window = [2, 5]"))
    assert_bad_input(run_check(path), "horizon", "window [2, 5] reaches beyond")


@pytest.mark.parametrize("cell", ["", "NaN", "nan"])
def test_nan_in_a_profile_names_file_and_row(tmp_path, cell):
    prices = f"# a comment line\nstep,price_per_mwh\n1,40\n2,45.5\n3,{cell}\n4,52\n"
    path = write_case(tmp_path, prices=prices)
    # line 5 of the file is step 3 (a comment and the header come first)
    assert_bad_input(run_check(path), "tiny.toml", "prices.profile", "prices.csv, line 5 (step 3)",
                     "'price_per_mwh'", "expected a number")


def test_bad_cells_and_columns(tmp_path):
    load = "step,shape\n1,0.6\n2,lots\n3,0.8\n4,0.75\n"
    assert_bad_input(run_check(write_case(tmp_path, load=load)),
                     "base_load.profile", "load.csv, line 3 (step 2)", "reads 'lots'")
    load = "step,shape\n1,0.6\n2,-0.1\n3,0.8\n4,0.75\n"
    assert_bad_input(run_check(write_case(tmp_path, load=load)), "line 3 (step 2)", ">= 0")
    load = "step,level\n1,0.6\n2,0.7\n3,0.8\n4,0.75\n"
    assert_bad_input(run_check(write_case(tmp_path, load=load)), "no column 'shape'", "level")
    load = "step,shape\n1,0.6\n3,0.7\n2,0.8\n4,0.75\n"
    assert_bad_input(run_check(write_case(tmp_path, load=load)), "line 3", "expected 2")
    path = write_case(tmp_path, replace(VALID, 'profile = "load.csv"', 'profile = "gone.csv"'))
    assert_bad_input(run_check(path), "base_load.profile", "'gone.csv' not found")


@pytest.mark.parametrize(("old", "new", "key"), [
    ("n_devices = 30", "n_devices = -5", "ensembles[0].n_devices"),
    ("n_devices = 30", "n_devices = [30, -1]", "ensembles[0].n_devices"),
])
def test_negative_device_counts(tmp_path, old, new, key):
    path = write_case(tmp_path, replace(VALID, old, new))
    message = assert_bad_input(run_check(path), "tiny.toml", key, ">= 0")
    assert "-5" in message or "-1" in message


def test_device_sizing_is_one_of_two(tmp_path):
    path = write_case(tmp_path, replace(VALID, "n_devices = 30", "n_devices = 30\n"
                                                                 "share_of_peak_load = 0.3"))
    assert_bad_input(run_check(path), "ensembles[0]", "exactly one of n_devices, "
                                                      "share_of_peak_load or share_of_load")
    path = write_case(tmp_path, replace(VALID, "n_devices = 30", "n_devices = [30, 20, 10]"))
    assert_bad_input(run_check(path), "ensembles[0]", "3 entries but buses has 2")
    path = write_case(tmp_path, replace(VALID, "n_devices = 30", "share_of_peak_load = 1.5"))
    assert_bad_input(run_check(path), "ensembles[0].share_of_peak_load", "1.5")


def test_buses_that_do_not_exist(tmp_path):
    path = write_case(tmp_path, replace(VALID, "buses = [5, 17]", "buses = [5, 40]"))
    assert_bad_input(run_check(path), "tiny.toml", "ensembles[0].buses[1]", "bus 40 does not "
                     "exist on feeder 'ieee33'", "0..32")
    text = VALID + "\n[[limits.per_bus]]\nbuses = [99]\nv_min_pu = 0.93\n"
    assert_bad_input(run_check(write_case(tmp_path, text)), "limits.per_bus[0].buses[0]",
                     "bus 99 does not exist")
    text = replace(VALID, "[base_load]\nprofile = \"load.csv\"",
                   "[base_load]\nprofile = \"bus.csv\"\nkind = \"per_bus_mw\"")
    bus = "step,5,77\n1,0.1,0.1\n2,0.1,0.1\n3,0.1,0.1\n4,0.1,0.1\n"
    assert_bad_input(run_check(write_case(tmp_path, text, extra={"bus.csv": bus})),
                     "base_load.profile", "bus 77 does not exist")


def test_feeder_that_does_not_exist(tmp_path):
    path = write_case(tmp_path, replace(VALID, 'source = "ieee33"', 'source = "ieee999"'))
    assert_bad_input(run_check(path), "feeder.source", "'ieee999' is neither a library feeder")


@pytest.mark.parametrize(("limits", "key", "expected"), [
    ("v_min_pu = 1.0\nv_max_pu = 0.95", "limits", "v_min_pu 1.0 must be below v_max_pu 0.95"),
    ("v_min_pu = 0.95\nv_max_pu = 0.95", "limits", "v_min_pu 0.95 must be below"),
    ("v_min_pu = 0.90\nv_max_pu = 1.05\n[[limits.per_bus]]\nbuses = [17]\nv_min_pu = 1.06",
     "limits.per_bus[0]", "at bus 17 v_min_pu 1.06 >= v_max_pu 1.05"),
    ("v_min_pu = 0.90\nv_max_pu = 1.05\n[[limits.per_bus]]\nbuses = [17]\nv_min_pu = 0.97\n"
     "v_max_pu = 0.96", "limits.per_bus[0]", "v_min_pu 0.97 must be below v_max_pu 0.96"),
    ("v_min_pu = -0.9\nv_max_pu = 1.05", "limits.v_min_pu", "expected a number > 0, got -0.9"),
])
def test_crossed_voltage_limits(tmp_path, limits, key, expected):
    path = write_case(tmp_path, replace(VALID, "v_min_pu = 0.90\nv_max_pu = 1.05", limits))
    assert_bad_input(run_check(path), "tiny.toml", f"{key}: ", expected)


def test_chain_errors(tmp_path):
    explicit = ("[ensembles.chain]\ntransition = [[0.5, 0.6], [0.5, 0.5]]\n"
                "power_kw = [3.0, 0.0]")
    path = write_case(tmp_path, replace(VALID, "[ensembles.chain.tcl]\nrated_power_kw = 5.6",
                                        explicit))
    assert_bad_input(run_check(path), "ensembles[0].chain", "column 1 sums to 1.1")
    path = write_case(tmp_path, replace(VALID, "rated_power_kw = 5.6",
                                        "rated_power_kw = 5.6\nstep_minutes = 5"))
    assert_bad_input(run_check(path), "ensembles[0].chain.tcl.step_minutes",
                     "differs from horizon.step_minutes")
    path = write_case(tmp_path, replace(VALID, "rated_power_kw = 5.6", "ambient_degc = 10.0"))
    assert_bad_input(run_check(path), "ensembles[0].chain.tcl", "ambient_degc")
    path = write_case(tmp_path, replace(VALID, "n_devices = 30", "n_devices = 30\n"
                                                                 "gamma = [1.0, 2.0]"))
    assert_bad_input(run_check(path), "ensembles[0].gamma", "2 weights for a chain of 8 states")


def test_demand_response_errors(tmp_path):
    dr = VALID + '\n[mode]\nkind = "demand_response"\n'
    assert_bad_input(run_check(write_case(tmp_path, dr)), "mode", "needs a [mode.request]")
    empty = "step,request_mw\n1,\n2,\n3,\n4,\n"
    text = dr + '[mode.request]\nprofile = "request.csv"\n'
    assert_bad_input(run_check(write_case(tmp_path, text, extra={"request.csv": empty})),
                     "mode.request.profile", "every step of the solved window (1..4) is empty")
    text = dr + "[mode.request]\nshed_share = 0.1\nfrom_hour = 17\nto_hour = 19\n"
    assert_bad_input(run_check(write_case(tmp_path, text)), "mode.request",
                     "no solved step starts between from_hour 17 and to_hour 19")
    text = dr + "[mode.request]\nshed_share = 0.1\nfrom_hour = 0\n"
    assert_bad_input(run_check(write_case(tmp_path, text)), "mode.request", "all of shed_share")
    text = dr + "deviation_penalty_per_mwh = -3\n[mode.request]\nshed_share = 0.1\n" \
                "from_hour = 0\nto_hour = 1\n"
    assert_bad_input(run_check(write_case(tmp_path, text)), "mode.deviation_penalty_per_mwh",
                     "expected a number > 0, got -3")


def test_bad_overrides(tmp_path):
    path = write_case(tmp_path)
    assert_bad_input(run_check(path, "--set", "v_mn_pu=0.9"), "v_mn_pu", "unknown key")
    assert_bad_input(run_check(path, "--set", "v_min_pu=1.2"), "limits",
                     "v_min_pu 1.2 must be below v_max_pu 1.05", "after overrides")
    assert_bad_input(run_check(path, "--set", "share_of_peak_load=0.3"),
                     "override share_of_peak_load", "no element of the case has")
    assert_bad_input(run_check(path, "--set", "v_min_pu"), "expected KEY=VALUE")
    result = run_check(path, "--set", "v_min_pu=0.85", "--set", "ensembles[0].n_devices=10")
    assert result.exit_code == 0, result.stderr


def test_many_problems_are_listed_together(tmp_path):
    text = replace(replace(VALID, "steps = 4", 'steps = "4"'), "n_devices = 30", "n_devices = -1")
    message = assert_bad_input(run_check(write_case(tmp_path, text)), "2 problems")
    assert "horizon.steps" in message and "ensembles[0].n_devices" in message


def test_case_error_is_an_input_error_with_the_problems(tmp_path):
    path = write_case(tmp_path, replace(VALID, "n_devices = 30", "n_devices = -5"))
    with pytest.raises(CaseError) as info:
        load_case(path)
    assert isinstance(info.value, ValueError)
    assert info.value.path == path
    assert [key for key, _ in info.value.problems] == ["ensembles[0].n_devices"]


@settings(max_examples=40, deadline=None)
@given(n_steps=st.integers(1, 30), comments=st.lists(st.integers(0, 30), max_size=6),
       data=st.data())
def test_profile_errors_point_at_the_right_line(tmp_path_factory, n_steps, comments, data):
    """Property: wherever the bad cell and the comment lines are, the message names the file
    line of that cell and its step."""
    bad_step = data.draw(st.integers(1, n_steps))
    lines = ["step,value"] + [f"{k},{'' if k == bad_step else k * 0.5}"
                              for k in range(1, n_steps + 1)]
    for position in sorted(comments, reverse=True):
        lines.insert(min(position, len(lines)), "# note")
    folder = tmp_path_factory.mktemp("profile")
    (folder / "p.csv").write_text("\n".join(lines) + "\n")
    expected_line = next(number for number, line in enumerate(lines, start=1)
                         if line.startswith(f"{bad_step},"))
    reader = Profiles(folder / "case.toml", n_steps)
    with pytest.raises(CaseError, match=re.escape(f"p.csv, line {expected_line} "
                                                  f"(step {bad_step})")):
        reader.column("key", "p.csv", "value")
    values = reader.column("key", "p.csv", "value", allow_missing=True)
    assert np.isnan(values[bad_step - 1]) and np.isfinite(np.delete(values, bad_step - 1)).all()


@given(st.lists(st.one_of(st.text("abcxyz_", min_size=1, max_size=5), st.integers(0, 9)),
                max_size=6).filter(lambda parts: not parts or isinstance(parts[0], str)))
def test_key_path_reads_back(parts):
    from hybrid.cases.overrides import parse_path

    text = key_path(parts)
    assert (parse_path(text) if parts else []) == parts


@pytest.mark.parametrize(("prices", "fragments"), [
    ("step,price_per_mwh,price_per_mwh\n1,40,1\n2,45.5,1\n3,60,1\n4,52,1\n",
     ["prices.csv, line 1", "name every column once"]),
    ("# a comment\n# another\nstep,price_per_mwh\n1,40\n2,45.5,7\n3,60\n4,52\n",
     ["prices.csv, line 5", "3 cell(s), but the header (line 3) has 2"]),
    ("step,price_per_mwh\n1,40\n\"2,45.5\n3,60\n4,52\n", ["prices.csv, line 3", "not a CSV line"]),
    ("step,price_per_mwh\n1,40\n2,45.5\n3,1e400\n4,52\n", ["prices.csv, line 4 (step 3)"]),
])
def test_broken_csv_rows_name_the_file_line(tmp_path, prices, fragments):
    assert_bad_input(run_check(write_case(tmp_path, prices=prices)), "prices.profile", *fragments)


def test_non_utf8_files_name_the_line(tmp_path):
    path = write_case(tmp_path)
    (tmp_path / "prices.csv").write_bytes(PRICES.encode() + "# caf\u00e9\n".encode("latin-1"))
    assert_bad_input(run_check(path), "prices.csv, line 7: not UTF-8 text (byte 0xe9)")
    path = write_case(tmp_path)
    path.write_bytes(VALID.encode("utf-16"))
    assert_bad_input(run_check(path), "tiny.toml: line 1: not UTF-8 text")


def test_byte_order_marks_are_ignored(tmp_path):
    path = write_case(tmp_path)
    path.write_bytes(b"\xef\xbb\xbf" + VALID.encode())
    (tmp_path / "prices.csv").write_bytes(b"\xef\xbb\xbf" + PRICES.encode())
    (tmp_path / "load.csv").write_bytes(b"\xef\xbb\xbf" + LOAD.encode())
    result = run_check(path)
    assert result.exit_code == 0, result.stderr
    np.testing.assert_array_equal(load_case(path).problem().price_per_mwh, [40, 45.5, 60, 52])


def test_absurd_sizes_are_bad_input(tmp_path):
    path = write_case(tmp_path, replace(VALID, "step_minutes = 15", "step_minutes = 1e9"))
    assert_bad_input(run_check(path), "horizon.step_minutes", "<= 1440")
    path = write_case(tmp_path, replace(VALID, "rated_power_kw = 5.6",
                                        "rated_power_kw = 5.6\nbins_per_mode = 100000"))
    assert_bad_input(run_check(path), "ensembles[0].chain.tcl.bins_per_mode", "<= 500")
    load = "step,shape\n1,0.6\n2,1e10\n3,0.8\n4,0.75\n"
    text = replace(VALID, 'profile = "load.csv"', 'profile = "load.csv"\nscale = 1e300')
    assert_bad_input(run_check(write_case(tmp_path, text, load=load)), "base_load: load.csv, "
                     "line 3 (step 2): the base load of bus", "overflows (scale 1e+300)")


def test_relative_request_on_a_diverging_base_case_is_bad_input(tmp_path):
    text = (replace(VALID, 'profile = "load.csv"', 'profile = "load.csv"\nscale = 1e6')
            + '\n[mode]\nkind = "demand_response"\n[mode.request]\nshed_share = 0.1\n'
              "from_hour = 0\nto_hour = 1\n")
    assert_bad_input(run_check(write_case(tmp_path, text)), "mode.request: a relative request "
                     "needs the natural import", "did not converge")


def test_repeated_ensemble_names_name_the_key(tmp_path):
    entry = VALID[VALID.index("[[ensembles]]"):VALID.index("[limits]")]
    text = replace(VALID, "[limits]", entry + "[limits]")
    assert_bad_input(run_check(write_case(tmp_path, text)),
                     "ensembles: ensemble names must be unique; repeated: ['ac']")


@pytest.mark.parametrize(("option", "words"), [
    ('solver.ipopt.mu_strategy="bogus"', ["solver.ipopt.mu_strategy", "bogus", "not a valid"]),
    ("solver.ipopt.max_iter='many'", ["solver.ipopt.max_iter", "type mismatch"]),
    ("solver.ipopt.no_such_option=1", ["solver.ipopt.no_such_option", "No such"]),
])
def test_ipopt_options_ipopt_refuses_are_bad_input(option, words, tmp_path):
    """A pass-through Ipopt option is checked by Ipopt itself when the case is read: check and
    solve end in exit 2 naming the key, before any solve."""
    from click.testing import CliRunner

    from hybrid.cli.main import main

    case = Path(__file__).resolve().parents[1] / "cases" / "kerber-lv-current-limits.toml"
    for command in (["check", str(case)], ["solve", str(case), "--out", str(tmp_path / "out")]):
        result = CliRunner().invoke(main, [*command, "--set", option])
        assert result.exit_code == 2, result.output
        for word in words:
            assert word in result.output, (word, result.output)
    assert not (tmp_path / "out").exists()
