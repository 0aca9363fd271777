"""Running under systemd: the sd_notify protocol (READY, STATUS, WATCHDOG, STOPPING) and
real-time scheduling of the loop thread."""
from robotapp.service.notify import Notifier, ServiceNotifier
from robotapp.service.realtime import setup_realtime

__all__ = ["Notifier", "ServiceNotifier", "setup_realtime"]
