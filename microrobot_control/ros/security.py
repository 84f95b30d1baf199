"""Whether the middleware can honour ``ROS_SECURITY_ENABLE`` (SROS2), said in one line.

SROS2 needs a DDS built with its security plugins (authentication, access control,
cryptography). The Fast DDS of the PyPI ROS 2 wheels is built without them: with
``ROS_SECURITY_ENABLE=true`` and the ``Enforce`` strategy rcl then fails with "error not set",
and with ``Permissive`` it runs unsecured without a word. :func:`security_check` says which, in
one line, before anything starts.

How it knows: a Fast DDS built with security carries its built-in authentication plugin, whose
class id ``builtin.PKI-DH`` is in the library (Fast DDS's ``PKIDH.cpp``, compiled only with
``SECURITY=ON``); the wheels' ``libfastrtps`` does not (checked 2026-12-17, Fast DDS 2.14.5).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

#: The built-in authentication plugin's class id, present only in a Fast DDS built with security.
SECURITY_MARKER = b"builtin.PKI-DH"


def fastdds_libraries() -> list[Path]:
    """The Fast DDS libraries this process has loaded (from ``/proc/self/maps``)."""
    found: list[Path] = []
    try:
        maps = Path("/proc/self/maps").read_text().splitlines()
    except OSError:
        return found
    for line in maps:
        path = line.split()[-1] if line.split() else ""
        name = os.path.basename(path)
        if name.startswith(("libfastrtps.so", "libfastdds.so")) and Path(path) not in found:
            found.append(Path(path))
    return found


def has_security(library: Path) -> bool:
    """Whether ``library`` carries the DDS security plugins."""
    data = library.read_bytes()
    return SECURITY_MARKER in data


def security_check(env: Mapping[str, str] | None = None) -> tuple[str, bool]:
    """('', True) when security is off or the middleware can honour it; else (the line to print,
    whether to go on). ``Enforce`` asked but impossible: stop. ``Permissive``: go on, said.

    Call it after rclpy is imported (so that the middleware's libraries are loaded)."""
    env = os.environ if env is None else env
    if env.get("ROS_SECURITY_ENABLE", "").lower() != "true":
        return "", True
    libraries = fastdds_libraries()
    if not libraries or any(has_security(lib) for lib in libraries):
        return "", True  # another middleware, or a Fast DDS with security: rcl decides
    enforce = env.get("ROS_SECURITY_STRATEGY", "") == "Enforce"
    line = (
        f"ROS_SECURITY_ENABLE=true, but this middleware ({libraries[0].name}) was built "
        "without the DDS security libraries: no authentication, encryption or access control "
        "is possible"
    )
    if enforce:
        return f"{line}; ROS_SECURITY_STRATEGY=Enforce: not starting", False
    return f"{line}; running UNSECURED (ROS_SECURITY_STRATEGY is not Enforce)", True
