"""The central controller's MAVLink links to the two module flight controllers (owner: H7a).

`ModuleLink` (module_link.py) — one per module, pure I/O handed a Clock; `LinkStats` (link_stats.py);
`PendingCommand`/`CommandResult` (commands.py) — COMMAND_LONG with ACK, retries and reasons;
`ParamRead` (params.py) — non-blocking parameter reads; `FrameReader` (frame_reader.py) — damage-tolerant
frame reading; decoded module state (module_state.py); `LoopTiming` (loop_timing.py); the `famdq fly`
process set-up (fly_setup.py).
"""

from famdq_link.link.commands import CommandResult
from famdq_link.link.link_stats import LinkStats, LinkStatsSnapshot
from famdq_link.link.frame_reader import FrameReader
from famdq_link.link.module_link import COMPANION_COMPONENT_ID, COMPANION_SYSTEM_ID, ModuleLink
from famdq_link.link.module_state import Heartbeat, ModuleAttitude, StatusText, SysStatus, px4_mode_name
from famdq_link.link.params import ParamRead, decode_param_value

__all__ = ["ModuleLink", "LinkStats", "LinkStatsSnapshot", "CommandResult", "ParamRead", "decode_param_value",
           "Heartbeat", "ModuleAttitude", "StatusText", "SysStatus", "px4_mode_name",
           "COMPANION_SYSTEM_ID", "COMPANION_COMPONENT_ID", "FrameReader"]
