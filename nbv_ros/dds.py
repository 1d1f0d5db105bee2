"""The cell's default DDS transport profile (config/fastdds.xml) for Fast DDS participants.

Every process of the cell that makes a DDS participant calls :func:`use_cell_profile` before
``rclpy.init``. The built-in Fast DDS transports lose most 0.8 MB depth frames: the shared
memory segment is too small for one frame, and the default UDP socket buffers overflow (the
XML file's header has the figures). The profile only changes transports. Discovery stays with
``ROS_AUTOMATIC_DISCOVERY_RANGE``.

A user's own DDS configuration always wins. The profile is not applied when the process has
``FASTRTPS_DEFAULT_PROFILES_FILE``, ``FASTDDS_DEFAULT_PROFILES_FILE`` or
``FASTDDS_BUILTIN_TRANSPORTS`` set, when ``RMW_IMPLEMENTATION`` names a middleware other than
Fast DDS, or when ``NBV_DDS_PROFILE`` is ``0``/``off``/``none``.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Mapping, MutableMapping

from nbv_config.cell import config_file

# Setting any of these means the user configured Fast DDS themselves.
USER_DDS_VARIABLES = ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE',
                      'FASTDDS_BUILTIN_TRANSPORTS')
FAST_DDS_RMWS = ('rmw_fastrtps_cpp', 'rmw_fastrtps_dynamic_cpp')
# Fast DDS 2.14 (Jazzy) reads the profile file from this variable.
PROFILE_VARIABLE = 'FASTRTPS_DEFAULT_PROFILES_FILE'
OPT_OUT_VARIABLE = 'NBV_DDS_PROFILE'


def profile_path() -> Path:
    """config/fastdds.xml of the source tree, or of the installed package share."""
    return config_file('fastdds.xml')


def uses_fast_dds(environ: Mapping[str, str] | None = None) -> bool:
    """Whether ``RMW_IMPLEMENTATION`` (default: this process's environment) names Fast DDS,
    the Jazzy default when it is unset or empty.
    """
    env = os.environ if environ is None else environ
    return (env.get('RMW_IMPLEMENTATION') or FAST_DDS_RMWS[0]) in FAST_DDS_RMWS


def use_cell_profile(environ: MutableMapping[str, str] | None = None) -> Path | None:
    """Point Fast DDS at the cell's profile unless the user chose otherwise.

    Sets ``FASTRTPS_DEFAULT_PROFILES_FILE`` in ``environ`` (default: this process's environment,
    which child processes inherit). It has to run before the process's first participant,
    that is before ``rclpy.init``. Returns the profile's path, or None when it left the
    environment as it was.
    """
    env = os.environ if environ is None else environ
    if env.get(OPT_OUT_VARIABLE, '').strip().lower() in ('0', 'off', 'none', 'false'):
        return None
    if not uses_fast_dds(env):
        return None
    if any(env.get(name) for name in USER_DDS_VARIABLES):
        return None
    path = profile_path()
    env[PROFILE_VARIABLE] = str(path)
    return path
