"""The app on the mock board for the guidance tests, and the mock robot walking into something
it did not see: go at 0.1 s, a hard knock at 1.5 s (one gyro sample's acceleration), go again
at 2.5 s."""
import dataclasses

from hal.board import build_hal
from robotapp.app import App
from robotapp.config import load_board

MS = 1_000_000


def mock_app():
    """The app on the mock board: (app, hal, t0_ns)."""
    config = load_board("mock")
    hal = build_hal(config.devices, config.path)
    return App(hal, config), hal, hal.clock.now_ns()


def bumped_mock_app():
    """mock_app with the knock and the two go's: (app, hal, t0_ns)."""
    app, hal, t0 = mock_app()
    hal.speech_in.say(t0 + 100 * MS, "go")
    hal.speech_in.say(t0 + 2500 * MS, "go")
    read = hal.gyro.read

    def bumped():
        s = read()
        if s is not None and t0 + 1500 * MS <= s.t_ns < t0 + 1540 * MS:
            return dataclasses.replace(s, accel_mps2=(40.0, 0.0, 9.81))
        return s
    hal.gyro.read = bumped
    return app, hal, t0
