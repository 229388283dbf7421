"""Ctrl-C during a long precompute leaves no half-written table file and no cache entry."""

import os
import signal
import subprocess
import sys
import time


def interrupted_run(arguments, env, wait_for="transmittance:"):
    """Start the CLI, wait until the precompute is under way, send SIGINT to its process group."""
    process = subprocess.Popen(
        [sys.executable, "-m", "app.cli", *arguments],
        stderr=subprocess.PIPE,
        stdout=subprocess.DEVNULL,
        text=True,
        env=env,
        start_new_session=True,
    )
    seen = []
    deadline = time.time() + 240
    for line in process.stderr:
        seen.append(line)
        if wait_for in line or time.time() > deadline:
            break
    os.killpg(process.pid, signal.SIGINT)  # what a terminal's Ctrl-C does
    _, rest = process.communicate(timeout=240)
    return process.returncode, "".join(seen) + rest


def test_interrupted_precompute_leaves_nothing(tmp_path):
    env = dict(os.environ, ATMOS_WARP_CACHE=str(tmp_path / "cache"))
    output = tmp_path / "out" / "tables.npz"
    code, err = interrupted_run(["precompute", "--preset", "earth", "--size", "bruneton", "--orders", "2", "-o", str(output)], env)
    assert code == 130, err
    assert "interrupted" in err and "Traceback" not in err
    assert not output.exists()
    assert not (tmp_path / "out").exists() or list((tmp_path / "out").iterdir()) == []  # (its folder is made on writing)


def test_interrupted_cache_fill_leaves_no_entry(tmp_path):
    cache = tmp_path / "cache"
    env = dict(os.environ, ATMOS_WARP_CACHE=str(cache))
    queries = tmp_path / "q.csv"
    queries.write_text("altitude_m,view_zenith_deg,sun_zenith_deg,azimuth_deg\n0,10,30,0\n")
    code, err = interrupted_run(["radiance", "--preset", "earth", "--size", "bruneton", "--orders", "2", "--in", str(queries), "-o", str(tmp_path / "r.csv")], env)
    assert code == 130, err
    assert not (tmp_path / "r.csv").exists()
    assert not cache.exists() or list(cache.iterdir()) == []
