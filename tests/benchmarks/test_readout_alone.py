"""``benchmarks/readout_alone.py``: a keypoint readout trained alone reports its errors in a table."""

import pytest


def test_it_trains_and_reports_held_out_frames_and_start_frames(benchmark_script, tmp_path, capsys):
    from tests.conftest import write_aloha_shaped_store

    script = benchmark_script("readout_alone")
    demos = write_aloha_shaped_store(tmp_path / "oracle", lengths=(12, 9, 15), oracle_dims=13)
    starts = write_aloha_shaped_store(tmp_path / "starts", lengths=(1, 1, 1, 1), oracle_dims=13)
    assert script.main(["--demos", str(demos), "--starts", str(starts), "--held-out-starts", "2", "--val-episodes", "1",
                        "--steps", "3", "--every", "2", "--batch-size", "4", "--jitter"]) == 0
    out = capsys.readouterr().out
    rows = [line for line in out.splitlines() if line.startswith("| ") and line[2].isdigit()]
    assert [r.split("|")[1].strip() for r in rows] == ["2", "3"]
    assert all(float(r.split("|")[2]) >= 0 and float(r.split("|")[3]) >= 0 for r in rows)
    assert "threads" in out and "(1 of 4 rows)" in out
    assert script.main(["--demos", str(demos), "--starts", str(starts), "--held-out-starts", "0", "--val-episodes", "1",
                        "--steps", "1", "--batch-size", "4"]) == 0  # no held-out start frames: that column is empty
    last = capsys.readouterr().out.rstrip().splitlines()[-1].split("|")
    assert last[1].strip() == "1" and float(last[2]) >= 0 and last[3].strip() == "-"
    with pytest.raises(SystemExit):
        script.main(["--demos", str(demos), "--start-share", "0.5"])  # a share without --starts
