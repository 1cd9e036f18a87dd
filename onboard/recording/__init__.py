"""Flight recordings (MCAP) and their replay: docs/recording.md.

writer.py (Recorder: crash-safe MCAP), schemas.py (channels and JSON schemas), wrappers.py
(RecordingNode / RecordingAutopilot: record at the node's feeding points), metadata.py,
rebuild.py (what rebuilds the node, and the rebuild), reader.py, replay.py (open-loop replay and comparison), cli.py
(`onboard replay`, `onboard capture-to-mcap`), convert.py (TNDMCAP → MCAP).
"""
