"""The lifetime both serial drivers share: bring the device up, serve it until the line fails,
then close, wait with bounded exponential backoff and try again, until told to stop.

Every failure is counted (`device_errors`) and logged once; every recovery after the first
connection is counted (`reconnects`).  A driver subclasses ReconnectingDevice and provides
bring_up() and serve_until_lost(); it has `p` (with port, backoff_min_s, backoff_max_s),
`counters`, `log`, `stop_event` and `state`."""
from __future__ import annotations


class DeviceError(RuntimeError):
    """The device did not answer as it should (timeout, bad reply, closed line)."""


class ReconnectingDevice:
    device_name = "device"          # the prefix of this driver's log lines
    reconnected_message = "reconnected"

    def bring_up(self) -> None:
        raise NotImplementedError

    def serve_until_lost(self) -> None:
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError

    def while_away(self, backoff_s: float) -> None:
        """Between a failure and the next attempt."""
        self.stop_event.wait(backoff_s)

    def shutdown(self) -> None:
        """Once, after the stop was requested."""
        self.close()

    def run(self) -> None:
        backoff = self.p.backoff_min_s
        first = True
        while not self.stop_event.is_set():
            try:
                self.bring_up()
                self.state = "ready"
                if not first:
                    self.counters.count("reconnects")
                    self.log.info(f"{self.device_name}: {self.reconnected_message}")
                first = False
                backoff = self.p.backoff_min_s
                self.serve_until_lost()
            except Exception as e:  # noqa: BLE001 - whatever the line brings, the driver lives on
                self.state = "degraded"
                self.counters.count("device_errors")
                self.log.once("device_error", f"{self.device_name}: {e}; reopening {self.p.port} in {backoff:.1f} s")
                self.close()
                self.while_away(backoff)
                backoff = min(backoff * 2, self.p.backoff_max_s)
        self.shutdown()
