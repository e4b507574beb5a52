"""`safegil flash FIRMWARE.bin --uri radio://...`: write a firmware image to the Crazyflie's STM32
through cflib's bootloader (cflib.bootloader.Bootloader), read it back and compare.

Checks before anything is sent: the file exists, is a raw .bin (not the .elf, .hex or a release
.zip), fits the STM32's application flash, and starts with a Cortex-M vector table for the
Crazyflie 2.x STM32F405 (initial stack pointer in SRAM/CCM, reset handler a Thumb address in
flash above the 16 KB bootloader): an nRF51 image or random bytes are refused as the wrong target.
"""
from __future__ import annotations

import contextlib
import struct
import sys
import zipfile
from pathlib import Path

from crazy_safegil.errors import UserError
from crazy_safegil.progress import ProgressBar

STM32_FLASH_BASE = 0x08000000
STM32_APP_START = 0x08004000           # the bootloader keeps the first 16 KB
STM32_FLASH_END = 0x08100000           # 1 MB
STM32_APP_MAX_BYTES = STM32_FLASH_END - STM32_APP_START
SRAM = (0x20000000, 0x20020000)        # 128 KB SRAM (+ 64 KB CCM at 0x10000000)
CCM = (0x10000000, 0x10010000)
TARGET_STM32 = 0xFF


class FlashError(UserError):
    """The image or the link is not usable for flashing."""


def check_image(path) -> bytes:
    """The bytes of a valid STM32 application image, or FlashError saying what is wrong."""
    p = Path(path)
    if not p.is_file():
        raise FlashError(f"{p} does not exist; build the firmware first (see docs/onboard_policy.md)")
    size = p.stat().st_size
    if size > STM32_APP_MAX_BYTES:               # before reading it: a wrong file may be gigabytes
        raise FlashError(f"{p} is {size} bytes, more than the {STM32_APP_MAX_BYTES} bytes of application flash")
    data = p.read_bytes()
    if not data:
        raise FlashError(f"{p} is empty; rebuild the firmware")
    if data[:4] == b"\x7fELF":
        raise FlashError(f"{p} is an ELF file; flash the raw image build/cf2.bin, not cf2.elf")
    if data[:1] == b":":
        raise FlashError(f"{p} looks like Intel HEX; flash the raw image build/cf2.bin")
    if zipfile.is_zipfile(p):
        raise FlashError(f"{p} is a zip (a release bundle); use `cfloader flash {p}` or unpack the STM32 .bin")
    if len(data) > STM32_APP_MAX_BYTES:
        raise FlashError(f"{p} is {len(data)} bytes, more than the {STM32_APP_MAX_BYTES} bytes of application flash")
    if len(data) < 8:
        raise FlashError(f"{p} is only {len(data)} bytes: not a firmware image")
    sp, reset = struct.unpack_from("<II", data, 0)
    if not (SRAM[0] < sp <= SRAM[1] or CCM[0] < sp <= CCM[1]):
        raise FlashError(f"{p} does not start with an STM32F405 vector table (stack pointer 0x{sp:08x} is not in "
                         f"SRAM): wrong target or not a firmware image; flash the STM32 cf2.bin")
    if not (reset & 1) or not (STM32_APP_START <= (reset & ~1) < STM32_APP_START + len(data)):
        hint = " (this looks like an nRF51 image)" if reset < STM32_FLASH_BASE else ""
        raise FlashError(f"{p}: reset vector 0x{reset:08x} is not a Thumb address inside the image at "
                         f"0x{STM32_APP_START:08x}{hint}; flash the STM32 cf2.bin built for the Crazyflie 2.x")
    return data


def check_uri(uri: str) -> None:
    if uri.startswith("usb://"):
        # cflib's warm boot reopens the link as usb://N?safelink=0, which its USB driver refuses (a
        # None link: "'NoneType' object has no attribute 'send_packet'"), and its bootloader is
        # reached over radio://0/0/2M/B1... whatever the URI: a Crazyradio is needed either way.
        raise FlashError(f"cannot flash over {uri}: cflib reaches the bootloader over a Crazyradio only; plug one "
                         f"in and use --uri radio://0/80/2M/E7E7E7E7E7 (the Crazyflie may stay on USB for power)")
    if not uri.startswith("radio://"):
        raise FlashError(f"cannot flash over {uri!r}: the bootloader needs radio://0/80/2M/E7E7E7E7E7 (a Crazyradio)")


def _link_error(exc: Exception, uri: str) -> FlashError:
    from crazy_safegil.teleop.flight import advice

    msg = str(exc)
    hint = advice(uri, msg)              # the words `fly` uses (no Crazyradio: the udev rules)
    if hint:
        return FlashError(hint)
    return FlashError(f"the bootloader link on {uri} failed: {msg.splitlines()[0] if msg else type(exc).__name__}")


def verify(read_page, image: bytes, start_page: int, page_size: int, progress=None) -> None:
    """Read back every page of the image with read_page(page) -> bytes and compare."""
    pages = (len(image) + page_size - 1) // page_size
    for k in range(pages):
        want = image[k * page_size:(k + 1) * page_size]
        got = read_page(start_page + k)
        if got is None:
            raise FlashError(f"verification: no answer reading back page {start_page + k}; flash again")
        if bytes(got[:len(want)]) != want:
            raise FlashError(f"verification failed at flash page {start_page + k}: the image on the Crazyflie "
                             f"differs from the file; flash again (and keep the Crazyflie close to the radio)")
        if progress:
            progress(k + 1, pages)


def flash(image_path, uri: str, verify_after: bool = True, out=sys.stderr) -> dict:
    """Flash and verify. Returns {'bytes', 'pages', 'verified'}."""
    data = check_image(image_path)
    check_uri(uri)
    import cflib.crtp
    from cflib.bootloader import Bootloader, Target

    cflib.crtp.init_drivers()
    bl = Bootloader(uri)
    try:
        try:
            started = bl.start_bootloader(warm_boot=True)
        except Exception as exc:  # noqa: BLE001 - cflib raises bare Exceptions for link problems
            raise _link_error(exc, uri) from None
        if not started:
            raise FlashError(f"no Crazyflie answered at {uri}: switch it on, check the URI (channel, rate, "
                             f"address) or start it in bootloader mode (hold the power button 3 s)")
        targets = bl._cload.targets
        if TARGET_STM32 not in targets:
            raise FlashError("the bootloader reports no STM32 target: this is not a Crazyflie 2.x")
        t = targets[TARGET_STM32]
        room = (t.flash_pages - t.start_page) * t.page_size
        if len(data) > room:
            raise FlashError(f"the image ({len(data)} bytes) does not fit the {room} bytes of flash the bootloader "
                             f"offers")
        try:
            bl.flash(str(image_path), [Target("cf2", "stm32", "fw", [], [])])
        except Exception as exc:  # noqa: BLE001
            raise FlashError(f"flashing failed ({exc or type(exc).__name__}); the old firmware may be partly "
                             f"overwritten: the bootloader stays available, flash again") from None
        verified = False
        if verify_after:
            with ProgressBar("verifying", out, unit="pages") if out is not None else contextlib.nullcontext() as bar:
                verify(lambda page: bl._cload.read_flash(TARGET_STM32, page), data, t.start_page, t.page_size, bar)
            verified = True
        bl.reset_to_firmware()
        return {"bytes": len(data), "pages": (len(data) + t.page_size - 1) // t.page_size, "verified": verified}
    finally:
        bl.close()
