"""Load: gfem_node under a 1 kHz pose stream plus cut lines, then bursts (the CI variant of
`python -m benchmarks.soak`, whose harness this runs: ~20 s of soak instead of 10 minutes).

gfem_node runs as its own process (block, 1k tets, 50 Hz, recording to MCAP); the device node is
in this process. One run of the harness (module fixture, ~45 s on a 2-core CPU) feeds every test
below. The bounds are for a shared 2-core CI machine; each says where it comes from.
"""

import os
import sys

import pytest

from benchmarks import soak

SOAK_S = 20.0


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    # A domain of its own (1..101: higher ids break Fast DDS discovery between processes), apart
    # from test_node's 1 + pid % 100 band only by chance, so overridable for parallel CI jobs.
    domain = int(os.environ.get("GFEM_LOAD_DOMAIN", 60 + os.getpid() % 31))
    r = soak.run(duration=SOAK_S, domain=domain, seed=1, cut_every=2.0, reset_every=10.0,
                 workdir=tmp_path_factory.mktemp("soak"), settle_s=1.0)
    print("\n".join(soak.summary_lines(r)), file=sys.stderr)  # shown with -s or on a failure
    return r


def _context(r):
    a = r["analysis"]
    return (f"analysis {a}; stop {r['stop']}; node log {r['node_log']['first_traceback'] or r['node_log']['tail']}")


def test_node_survives_soak_and_bursts(results):
    r = results
    assert r["alive_after_soak"] and r["alive_at_end"], _context(r)
    assert r["soak"]["resets"] and all(x["ok"] for x in r["soak"]["resets"]), r["soak"]["resets"]
    assert r["tracebacks_before_stop"] == 0, r["node_log"]["first_traceback"]  # no thread of the node died
    # Not asserted: a clean exit code at SIGINT. The node's main() sometimes exits 1 with a
    # RuntimeError from rclpy's take_message when SIGINT lands inside it (see the soak report);
    # the recording is closed either way (test_recording_reads_back).
    assert not r["stop"]["killed"], "gfem_node did not exit within 60 s of SIGINT"


def test_memory_stays_flat(results):
    rss = results["analysis"]["anon_mb"]
    # RssAnon (heap; VmRSS also counts shared-library pages the kernel drops and maps back under
    # memory pressure: +-150 MB on a shared machine), from the end of the warm-up (10 % of the
    # soak) to the end of the run, bursts included. Measured on the 2-core dev machine: 5.6-8.5 MB
    # in 4 runs, warm-up that the 10-minute soak shows levelling off (0.43 MB/min over minutes
    # 1-10) plus 2-4 MB while the cut burst enlarges the surface. 30 MB is 3.5x the worst: it
    # catches a gross leak of >= ~1 MB/s (e.g. every pose and wrench message kept, ~1.4k/s at
    # ~0.7 kB), not a slow one: that is what the 10-minute soak's slope is for.
    assert rss["growth_to_end_of_run_mb"] < 30.0, rss
    threads = results["analysis"]["threads"]
    assert threads["max"] - threads["min"] <= 2, f"thread count changed: {threads}"  # no thread per request


def test_wrench_rate_holds(results):
    rate = results["analysis"]["wrench_rate_hz"]
    # 1 kHz asked. The node is one Python process whose simulation, haptic, executor and recorder
    # threads share the GIL (~1 core), and this process's 1 kHz device takes ~40 % of the other
    # core: measured 390-620 Hz on average over 20 s on the 2-core dev machine while other jobs
    # ran (load 3-5), 543 Hz over the 10-minute soak (p5 412 Hz). 300 Hz leaves ~25 % below the
    # worst 20-s mean for a busier CI neighbour; below it the node is not rendering haptics.
    assert rate["mean"] > 300.0, rate


def test_no_non_finite_wrench(results):
    assert results["non_finite_wrenches"] == 0, results["first_non_finite_wrench"]
    assert results["analysis"]["non_finite_wrenches"] == 0
    assert results["last_diagnostics"].get("non_finite_steps", 0) == 0


def test_bursts_are_absorbed_and_the_node_answers(results):
    for name in ("burst_poses", "burst_cuts"):
        b = results[name]
        assert b["alive"], (name, b)
        assert b["answer"]["ok"] and b["answer"]["seconds"] < 5.0, (name, "get_parameters", b["answer"])
        assert b["first_wrench_after_s"] is not None and b["first_wrench_after_s"] < 5.0, (name, b)
        assert b["next_diagnostics_s"] is not None and b["next_diagnostics_s"] < 5.0, (name, b)
        assert b["wrench_rate_after_hz"] >= 0.5 * b["wrench_rate_before_hz"], (name, b)
        assert b["counters_consistent"], (name, b)
    p = results["burst_poses"]
    assert p["publish_s"] < 2.0, p  # 10k poses "within ~1 s" (this process publishes 10-25k/s)
    # Valid poses are refused only by the jump check and the stamp-age check: the burst plays 10 s
    # of motion in < 1 s, and the node takes only the latest pose when it gets to it (depth 1), so
    # it sees big steps; and the burst is a backlog: its 10k poses are stamped when built, before
    # publishing starts, so those the node gets to more than max_stamp_age (1 s) later are stale
    # and refused as such (issue 19; seen on the loaded 2-core machine).
    kinds = results["node_log"]["warning_kinds"]
    assert not [k for k in kinds if "pose rejected" in k and "jumped" not in k and "max_stamp_age" not in k], kinds
    c = results["burst_cuts"]
    assert c["cut_edges"] > 0, "the burst's cuts broke edges"
    assert c["reset_after"]["ok"] and c["reset_after"]["seconds"] < 5.0, c["reset_after"]


def test_no_cut_line_lost_in_a_burst(results):
    c = results["burst_cuts"]
    assert c["cuts_lost"] == 0 and c["lossless"], c


def test_recording_reads_back(results):
    rec = results["recording"]
    assert rec["reads_back"], rec
    assert not rec["truncated"] and rec["message_count"] == rec["messages_read"] > 0
    topics = rec["topics"]
    for topic in ("/tool/measured_cp", "/tool/contact_wrench", "/cut_line", "/gfem/step/tool_pose", "/diagnostics"):
        assert topics.get(topic, 0) > 0, (topic, topics)
    # Every wrench the node had published at its last /diagnostics is in the file (none dropped).
    assert rec["wrenches_recorded"] >= rec["wrenches_published"], rec
    assert rec["poses_recorded"] >= rec["poses_received_plus_rejected"], rec
