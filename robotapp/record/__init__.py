"""Recording a walk as MCAP (Foxglove schemas, JSON) for viewing and for bit-exact replay.

    rec = robotapp.record.attach(app, "walk.mcap")   # before app.run(); closes itself at the end

For each new `robot.last_percept` it writes a flow summary to /perception/flow and the
safety histogram to /perception/safety_histogram.
"""
from robotapp.record.recorder import Recorder, attach
from robotapp.record.writer import RecordOptions

__all__ = ["Recorder", "RecordOptions", "attach"]
