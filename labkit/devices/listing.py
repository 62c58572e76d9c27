"""What is connected: RealSense cameras and serial ports (``python -m labkit devices``)."""

from __future__ import annotations

import dataclasses

__all__ = ["RealSenseInfo", "SerialPortInfo", "list_realsense", "list_serial_ports",
           "print_devices"]


@dataclasses.dataclass(frozen=True)
class RealSenseInfo:
    serial: str
    name: str
    firmware: str
    usb_type: str  # "3.2", "2.1", ... ("" when the device does not say)


@dataclasses.dataclass(frozen=True)
class SerialPortInfo:
    device: str  # what to pass as ``port=``
    description: str
    hwid: str
    usb: bool  # has USB vendor/product ids (the ESP32 and the Arduino do)


def list_realsense() -> list[RealSenseInfo]:
    """The RealSense devices librealsense sees (empty without pyrealsense2)."""
    try:
        import pyrealsense2 as rs
    except ModuleNotFoundError:
        return []
    out = []
    for dev in rs.context().query_devices():

        def info(key, dev=dev):
            try:
                return str(dev.get_info(key)) if dev.supports(key) else ""
            except RuntimeError:
                return ""

        out.append(RealSenseInfo(
            serial=info(rs.camera_info.serial_number),
            name=info(rs.camera_info.name),
            firmware=info(rs.camera_info.firmware_version),
            usb_type=info(rs.camera_info.usb_type_descriptor),
        ))
    return out


def list_serial_ports() -> list[SerialPortInfo]:
    """Serial ports pyserial finds (``serial.tools.list_ports``), USB ones first."""
    try:
        from serial.tools import list_ports
    except ModuleNotFoundError:
        return []
    ports = [
        SerialPortInfo(p.device, p.description or "", p.hwid or "", p.vid is not None)
        for p in list_ports.comports()
    ]
    return sorted(ports, key=lambda p: (not p.usb, p.device))


def print_devices() -> int:
    """Print the cameras and serial ports; returns 0 (finding none is not an error)."""
    try:
        import pyrealsense2  # noqa: F401

        have_rs = True
    except ModuleNotFoundError:
        have_rs = False
    cams = list_realsense()
    print("RealSense cameras:")
    if not have_rs:
        print("  pyrealsense2 is not installed (pip install pyrealsense2): cannot look")
    elif not cams:
        print("  no RealSense devices found (plug the camera into a USB 3 port)")
    for c in cams:
        usb = f"USB {c.usb_type}" if c.usb_type else "USB type unknown"
        warn = "  <- USB 2: use a USB 3 port and cable" if c.usb_type.startswith("2") else ""
        print(f"  {c.serial}  {c.name}  firmware {c.firmware}  {usb}{warn}")
    ports = list_serial_ports()
    usb_ports = [p for p in ports if p.usb]
    other = [p for p in ports if not p.usb]
    print("Serial ports:")
    try:
        import serial  # noqa: F401
    except ModuleNotFoundError:
        print("  pyserial is not installed (pip install pyserial): cannot look")
        return 0
    if not usb_ports:
        print("  no serial ports found with USB ids (the ESP32 and the Arduino show up as "
              "/dev/ttyUSB* or /dev/ttyACM*)")
    for p in usb_ports:
        print(f"  {p.device}  {p.description}  [{p.hwid}]")
    if other:
        print("  also built-in ports without USB ids: " + ", ".join(p.device for p in other))
    return 0
