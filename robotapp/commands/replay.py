"""`robotapp replay FILE.mcap [--check]`: run the app on a recorded walk.

The recorded sensor samples are fed through the whole app on the replay HAL (hal.replay) at
their recorded times: the loop ticks at the recorded tick times on a virtual clock, each
device returns what the robot read at that time on the walk, and the loop's overruns are
the recorded ones. With --check it exits 0 only if every drive command and every spoken
message is identical to the recording (same order, same tick time, same values), 1 if not.
"""
from __future__ import annotations

import json
import logging
import sys

from hal.board import DeviceConfig, build_hal, settings_class
from hal.errors import ConfigError, DeviceError
from hal.replay import format as fmt
from hal.replay.reader import load
from robotapp.app import App
from robotapp.config import parse_board

log = logging.getLogger("robotapp.replay")


def add_arguments(p) -> None:
    p.add_argument("file", help="the recording (FILE.mcap; its rotated segments are found beside it)")
    p.add_argument("--check", action="store_true",
                   help="exit 1 unless every drive command and spoken message equals the recording")
    p.add_argument("--show", type=int, default=5, metavar="N", help="differences to print (default 5)")


class ReplayApp(App):
    """The app, with the loop's overruns taken from the recording (they came from wall-clock
    tick durations the replay does not have)."""

    def __init__(self, hal, config, overruns: list[bool], **kw):
        super().__init__(hal, config, measure_jitter=False, **kw)
        self._recorded_overruns = list(overruns)
        self._tick_index = 0

    def overran_since_last_tick(self) -> bool:
        i, self._tick_index = self._tick_index, self._tick_index + 1
        return self._recorded_overruns[i] if i < len(self._recorded_overruns) else False


def build_replay(path: str, rec):
    meta = rec.meta
    origin = f"{meta.get('board_path', '?')} (as recorded in {path})"
    if meta.get("config_json"):
        config = parse_board(json.loads(meta["config_json"]), origin)
    else:
        import tomllib
        config = parse_board(tomllib.loads(meta.get("board_toml", "")), origin)
    devices = {"clock": DeviceConfig("replay", settings_class("clock", "replay")(file=path))}
    for role in meta.get("roles", "").split(","):
        if role:
            kind = "camera" if role == "ground_camera" else role
            devices[role] = DeviceConfig("replay", settings_class(kind, "replay")(file=path))
    hal = build_hal(devices, origin, options={"recording": rec})
    decisions = rec.decisions()
    app = ReplayApp(hal, config, [bool(d.get("overran")) for d in decisions])
    return app, hal, len(decisions)


def _fmt(item) -> str:
    if item is None:
        return "(nothing)"
    topic, t, payload = item
    return f"{topic} at {t} ns: {json.dumps(payload, sort_keys=True)}"


def compare(recorded: list, replayed: list, show: int) -> list[str]:
    diffs = []
    for i in range(max(len(recorded), len(replayed))):
        a = recorded[i] if i < len(recorded) else None
        b = replayed[i] if i < len(replayed) else None
        if a != b:
            if len(diffs) < show:
                diffs.append(f"  #{i}: recorded {_fmt(a)}\n        replayed {_fmt(b)}")
            else:
                diffs.append("")
    return diffs


def main(args) -> int:
    try:
        rec = load(args.file)
        app, hal, n_ticks = build_replay(args.file, rec)
    except ConfigError as exc:
        print(f"robotapp: {exc}", file=sys.stderr)
        return 2
    except DeviceError as exc:
        print(f"robotapp: cannot open the replay: {exc}", file=sys.stderr)
        return 1
    outputs = hal.extras.setdefault("replay_outputs", [])
    marks = []
    app.after_tick.append(lambda _robot: marks.append(len(outputs)))
    restore = app.stop.install_signal_handlers()
    try:
        report = app.run(n_ticks)
    except Exception:
        return 1
    finally:
        restore()
    print(report.summary())
    # A recording cut short (killed) has no outputs after its last tick: compare as much.
    replayed = outputs if rec.clean else outputs[:marks[-1] if marks else 0]
    replayed = [o for o in replayed if o[0] in fmt.CHECKED_TOPICS]
    recorded = rec.outputs(fmt.CHECKED_TOPICS)
    said = sum(1 for t, _, p in replayed if t == fmt.SPEECH_OUT_TOPIC and p["action"] == "say")
    print(f"replayed {app.loop.ticks} of {n_ticks} recorded ticks from {len(rec.paths)} file(s): "
          f"{sum(1 for o in replayed if o[0] == fmt.DRIVE_TOPIC)} drive commands, {said} messages spoken"
          + ("" if rec.clean else "; the recording was cut short (killed?), compared up to its last tick"))
    if not args.check:
        return 0
    if not rec.complete:
        print(f"check: impossible, the recording starts at segment {rec.first_segment}: rotation deleted "
              "the start of the run", file=sys.stderr)
        return 1
    if rec.dropped:
        print(f"check: impossible, the recorder dropped {rec.dropped} messages (the disk fell behind)",
              file=sys.stderr)
        return 1
    diffs = compare(recorded, replayed, args.show)
    if app.loop.ticks != n_ticks:
        print(f"check: FAILED, replayed {app.loop.ticks} ticks of {n_ticks}", file=sys.stderr)
        return 1
    if diffs:
        print(f"check: FAILED, {len(diffs)} of {max(len(recorded), len(replayed))} commands differ "
              f"({len(recorded)} recorded, {len(replayed)} replayed):", file=sys.stderr)
        for d in diffs[:args.show]:
            print(d, file=sys.stderr)
        return 1
    print(f"check: identical ({len(recorded)} drive commands and spoken messages)")
    return 0
