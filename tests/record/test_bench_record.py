"""`softtwin bench record --parts throughput`, a tiny run: the recorder's figures stand beside the bare
mcap writer and the bare Zenoh subscriber of the same work, with ratios and load; no timing assertions."""

from __future__ import annotations

from softtwin.cli.bench import format_results
from softtwin.cli.main import main
from softtwin_bench.record import throughput_case


def test_a_case_carries_the_bare_figures_the_ratios_and_the_load(tmp_path):
    case = throughput_case(tmp_path, 2000, 64, "zstd", fsync=False)
    rec, bare, floor = case["recorder"], case["bare_mcap"], case["bare_zenoh"]
    assert rec["written"] == 2000 and rec["dropped"] == 0 and floor["received"] == 2000
    assert case["ratio"] == rec["msg_per_s"] / bare["msg_per_s"]
    assert case["ratio_to_zenoh"] == rec["msg_per_s"] / floor["msg_per_s"]
    assert len(case["load_start"]) == 3 and len(case["load_end"]) == 3
    assert not list(tmp_path.glob("*.mcap"))  # the case cleans up after itself
    text = format_results({"64B zstd": case})
    assert "bare mcap" in text and "bare Zenoh subscriber" in text and "ratio" in text and "load" in text


def test_unknown_parts_are_refused(capsys):
    assert main(["bench", "record", "--parts", "throughput,bogus"]) == 2
    assert "--parts takes throughput" in capsys.readouterr().err
