"""The Player driver: robots served by a Player 3.x server (Stage's simulated pioneers, or real ones).

:mod:`.xdr` is the wire format, :mod:`.client` one connection, :mod:`.driver` the bite driver,
:mod:`.world` the Stage world generated from a team, :mod:`.fleet` a real Player+Stage started for
``bite run --driver player``, :mod:`.plugin` the plugin (``DRIVER``) bite finds by the name
``player``.
"""

from .client import PlayerClient, PlayerError
from .driver import PlayerClock, PlayerDriver, PlayerOptions
from .fleet import StageFleet, find_player
from .plugin import DRIVER
from .world import StageRobot, stage_robots, stage_world, write_stage_world

__all__ = [
    "DRIVER",
    "PlayerClient",
    "PlayerClock",
    "PlayerDriver",
    "PlayerError",
    "PlayerOptions",
    "StageFleet",
    "StageRobot",
    "find_player",
    "stage_robots",
    "stage_world",
    "write_stage_world",
]
