"""Find the package's installed data (``share/ev_sim_ros``): configs, cycles, msg_defs, launch.

Lookup order: the ament index (colcon / ROS installs), then ``<sys.prefix>/share/ev_sim_ros``
(``pip install .``), then the source checkout that an editable install points at.
"""

from __future__ import annotations

import os
import sys
from functools import cache
from pathlib import Path

PACKAGE = 'ev_sim_ros'


class ShareDirNotFoundError(RuntimeError):
    """The package's share directory is not installed anywhere we look."""


def _candidates() -> list[Path]:
    found: list[Path] = []
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_share_directory

        try:
            found.append(Path(get_package_share_directory(PACKAGE)))
        except (PackageNotFoundError, OSError):  # OSError: AMENT_PREFIX_PATH unset
            pass
    except ImportError:
        pass
    found.append(Path(sys.prefix) / 'share' / PACKAGE)
    # Editable install (pip install -e .): the data sits beside the package in the checkout.
    found.append(Path(__file__).resolve().parent.parent)
    return found


@cache
def share_dir() -> Path:
    """Return the installed share directory of ev_sim_ros (holds config/, msg_defs/, launch/)."""
    override = os.environ.get('EV_SIM_ROS_SHARE')
    candidates = [Path(override)] if override else _candidates()
    for path in candidates:
        if (path / 'msg_defs' / 'topics.yaml').is_file() and (path / 'config').is_dir():
            return path
    raise ShareDirNotFoundError(
        'ev_sim_ros data not found (looked in ' + ', '.join(map(str, candidates))
        + '): reinstall the package (pip install . or colcon build) or set EV_SIM_ROS_SHARE'
    )


def config_path(*parts: str) -> Path:
    """Path of a file under the installed ``config/`` folder."""
    return share_dir().joinpath('config', *parts)


def msg_defs_path(*parts: str) -> Path:
    """Path of a file under the installed ``msg_defs/`` folder."""
    return share_dir().joinpath('msg_defs', *parts)
