"""Alarms name their arm (the violated rule's) in the streaming and the batch paths, and the
replay reads its input log once (the kept frame payloads feed the output)."""

from __future__ import annotations

from twin.logs import read_log
from viz.loops.replay_loop import LogSource, Replay, ReplayWriter


def test_envelope_alarms_carry_the_arm_in_stream_and_batch(clean_envelope_monitor, sim_logs):
    monitor = clean_envelope_monitor
    source = LogSource.open(sim_logs["faulty"])
    batch = monitor.run(source.recording())
    envelope = [a for a in batch.alarms if a.source == "envelope"]
    assert envelope and all(a.arm in source.arms for a in envelope)
    assert all(f"({a.arm})" in a.reason for a in envelope)  # the text and the field agree
    result = Replay(source, monitor, fast=True).run()
    streamed = [(a["start"], a["arm"]) for a in result.alarms if a["source"] == "envelope"]
    assert streamed == [(a.start, a.arm) for a in envelope]


def test_replay_output_copies_the_payloads_kept_by_the_one_read(
    clean_envelope_monitor, sim_logs, tmp_path
):
    source = LogSource.open(sim_logs["faulty"])
    n = len(source.t)
    assert len(source.log.payloads["/robot/joint_states"]) == n
    out = tmp_path / "o.mcap"
    writer = ReplayWriter(out, source, clean_envelope_monitor)
    Replay(source, clean_envelope_monitor, fast=True, writer=writer).run()
    log = read_log(out, keep_payloads=True)
    assert log.payloads["/robot/joint_states"] == source.log.payloads["/robot/joint_states"]
    assert [a["arm"] for a in log.alarms if a["event"] == "start"][0] in source.arms
