"""The byte link to a Falcon: a small `Transport` protocol and its pyftdi implementation.

The Falcon is an FTDI FT232R serial bridge with Novint's product id. Everything above this
module (firmware upload, the 1 kHz loop) only needs the handful of calls of `Transport`, so the
emulator (`microrobot_control.teleop.falcon.emulator`) can stand in for the USB device byte for
byte. pyftdi is imported when a `PyFtdiTransport` is opened, so this module imports without USB.
"""

from __future__ import annotations

import time
from types import TracebackType
from typing import Any, Protocol, runtime_checkable

from .errors import DeviceLost, FalconError, FalconNotFound
from .protocol import NORMAL_BAUD, PRODUCT_ID, VENDOR_ID

UDEV_HINT = (
    'add a udev rule such as SUBSYSTEM=="usb", ATTRS{idVendor}=="0403", '
    'ATTRS{idProduct}=="cb48", MODE="0666" and replug, or check the USB cable'
)


@runtime_checkable
class Transport(Protocol):
    """A serial link to a Falcon, at the level of the FTDI chip.

    `read` waits at most `timeout_s` for data and returns what is there (possibly fewer than
    `n` bytes, possibly part of a packet); ``b""`` means nothing came in time. Link failures
    raise `DeviceLost`.
    """

    def open(self) -> None:
        """Open the link (8 data bits, no parity, 1 stop bit, no flow control)."""

    def close(self) -> None:
        """Close the link; closing a closed link does nothing."""

    def set_baudrate(self, baudrate: int) -> int:
        """Set the baud rate [baud]; return the rate actually set."""

    def set_latency_timer(self, latency_ms: int) -> None:
        """Set the FTDI latency timer [ms]."""

    def set_dtr(self, state: bool) -> None:
        """Drive the DTR line (True = high)."""

    def set_rts(self, state: bool) -> None:
        """Drive the RTS line (True = high)."""

    def purge(self) -> None:
        """Drop whatever is in the receive and transmit buffers."""

    def write(self, data: bytes) -> int:
        """Send bytes; return how many were sent."""

    def read(self, n: int, timeout_s: float) -> bytes:
        """Receive up to `n` bytes, waiting at most `timeout_s` [s] for the first ones."""


class PyFtdiTransport:
    """`Transport` over pyftdi (libusb), for a real Falcon.

    Parameters
    ----------
    index : int
        Which Falcon when several are plugged in (0 = first enumerated).
    serial : str, optional
        USB serial number of the Falcon to open (more reliable than `index`).
    vendor, product : int
        USB ids, the Falcon's by default.

    Examples
    --------
    >>> with PyFtdiTransport() as link:  # doctest: +SKIP
    ...     link.write(packet)
    """

    def __init__(
        self,
        *,
        index: int = 0,
        serial: str | None = None,
        vendor: int = VENDOR_ID,
        product: int = PRODUCT_ID,
    ) -> None:
        self.index = index
        self.serial = serial
        self.vendor = vendor
        self.product = product
        self._ftdi: Any = None

    def __repr__(self) -> str:
        who = f"serial {self.serial}" if self.serial else f"index {self.index}"
        return f"PyFtdiTransport({self.vendor:04x}:{self.product:04x}, {who})"

    @property
    def is_open(self) -> bool:
        """True between `open` and `close`."""
        return self._ftdi is not None

    def __enter__(self) -> PyFtdiTransport:
        self.open()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def open(self) -> None:
        if self._ftdi is not None:
            return
        try:
            from pyftdi.ftdi import Ftdi
        except ImportError as exc:  # pragma: no cover - pyftdi is a dependency
            raise FalconNotFound(f"Falcon: pyftdi is not installed ({exc})") from None
        _register_ids(Ftdi, self.vendor, self.product)
        ftdi = Ftdi()
        where = f"USB {self.vendor:04x}:{self.product:04x}"
        where += f" serial {self.serial}" if self.serial else f" index {self.index}"
        try:
            ftdi.open(self.vendor, self.product, index=self.index, serial=self.serial)
        except Exception as exc:
            # OSError: absent, or no permission (USBError errno 13); ValueError: no libusb
            # backend; pyftdi's UsbToolsError derives from Exception only.
            raise FalconNotFound(f"Falcon not found at {where}: {exc}; {UDEV_HINT}") from None
        try:
            ftdi.set_line_property(8, 1, "N")
            ftdi.set_flowctrl("")
            ftdi.set_baudrate(NORMAL_BAUD)
        except Exception as exc:
            ftdi.close()
            raise DeviceLost(
                f"Falcon at {where}: cannot configure the serial line: {exc}"
            ) from None
        self._ftdi = ftdi

    def close(self) -> None:
        ftdi, self._ftdi = self._ftdi, None
        if ftdi is not None:
            try:
                ftdi.close()
            except Exception:  # closing a vanished device must not mask the first error
                pass

    def _device(self) -> Any:
        if self._ftdi is None:
            raise FalconError(f"{self!r}: not open")
        return self._ftdi

    def _lost(self, what: str, exc: BaseException) -> DeviceLost:
        return DeviceLost(f"Falcon USB link lost during {what}: {exc}")

    def set_baudrate(self, baudrate: int) -> int:
        try:
            return int(self._device().set_baudrate(baudrate))
        except (OSError, ValueError) as exc:
            raise self._lost(f"set_baudrate({baudrate})", exc) from None

    def set_latency_timer(self, latency_ms: int) -> None:
        try:
            self._device().set_latency_timer(latency_ms)
        except (OSError, ValueError) as exc:
            raise self._lost(f"set_latency_timer({latency_ms})", exc) from None

    def set_dtr(self, state: bool) -> None:
        try:
            self._device().set_dtr(state)
        except OSError as exc:
            raise self._lost("set_dtr", exc) from None

    def set_rts(self, state: bool) -> None:
        try:
            self._device().set_rts(state)
        except OSError as exc:
            raise self._lost("set_rts", exc) from None

    def purge(self) -> None:
        try:
            self._device().purge_buffers()
        except OSError as exc:
            raise self._lost("purge", exc) from None

    def write(self, data: bytes) -> int:
        try:
            return int(self._device().write_data(data))
        except OSError as exc:
            raise self._lost("write", exc) from None

    def read(self, n: int, timeout_s: float) -> bytes:
        ftdi = self._device()
        deadline = time.monotonic() + timeout_s
        try:
            while True:
                # one USB bulk read: returns after at most one latency-timer period
                data = ftdi.read_data_bytes(n, attempt=1)
                if data or time.monotonic() >= deadline:
                    return bytes(data)
        except OSError as exc:
            raise self._lost("read", exc) from None


def _register_ids(ftdi_class: Any, vendor: int, product: int) -> None:
    """Make pyftdi's URL tables know the Falcon, so ``ftdi://0x0403:0xcb48/1`` URLs work too."""
    try:
        if vendor not in ftdi_class.VENDOR_IDS.values():
            ftdi_class.add_custom_vendor(vendor)
        if product not in ftdi_class.PRODUCT_IDS.get(vendor, {}).values():
            ftdi_class.add_custom_product(vendor, product, "falcon")
    except ValueError:
        pass  # already registered (another transport did it first)
