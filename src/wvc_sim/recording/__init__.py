"""Record a live session to a rerun ``.rrd`` file, read it back, and replay it exactly (issue 4).

Writing (``Recorder``): a thread that every ~100 ms copies the new rows of ``runner.ring`` (from its own
cursor) and sends them with ``send_columns`` on one multi-series entity, at full rate, on one timeline:
``sim_time`` (a duration in integer ns, the monotonic step index times dt, so it never goes back across a
Reset; the reader's step is sim_time // dt). Only the 14 independent signals are stored at 1 kHz; the six
that are exact functions of them and of the parameters in force (t, fp_md = k_f f_md, and the port waves
u_m, v_m, u_s, v_s = (+-f + b v)/sqrt(2b) with v = k_p xm_dot at the master, xsd_dot at the slave) are
rebuilt by ``read_recording`` from the initial parameters and the command log (t restarts at each Reset),
so ``Recording.signals`` keeps all 20 (the waves to rounding, ~1e-15). Every command of ``runner.log``
goes in as a ``TextLog`` (for people) and as JSON (for ``replay_recording``); the initial ``Params`` are static
JSON. The 3-D scene (master handle, tool, tissue surface) is decimated to >= 30 Hz. A default blueprint lays the
viewer out like the live UI.

The file carries everything exact replay needs: the runner's initial parameters and *every* command since
step 0 (also those before recording started), each with its step index. ``realtime.replay`` re-simulates
them; the recorded rows are then compared step by step.

One job per module: ``layout`` (the entities, the format, the viewer's blueprint), ``codec`` (commands to and
from JSON), ``files`` (names, folder, free space, salvage), ``scene`` (the 3-D scene), ``writer`` (one rerun
stream to a file), ``recorder`` (the live recording thread), ``reader`` (a file read back), ``replay`` (a file
re-simulated), ``figures`` (summary figures for the CLI). The names below are re-exported from them.
"""

from __future__ import annotations

from .codec import decode_command, describe_command, encode_command, params_after
from .figures import GROUP_OF, REPORT_GROUPS, deviation_by_group, session_figures
from .files import DEFAULT_FOLDER, RecordingError, check_name, default_name, recording_path, salvage
from .layout import APP_ID, DERIVED, FORMAT, GROUPS, NOTES, PLOT_ROOT, STORED, Plot, blueprint, plots
from .reader import Recording, derive_signals, read_recording
from .recorder import Recorder
from .replay import override_log, replay_log, replay_recording
from .writer import Writer, write_recording

__all__ = [
    "APP_ID",
    "DEFAULT_FOLDER",
    "DERIVED",
    "FORMAT",
    "GROUPS",
    "GROUP_OF",
    "NOTES",
    "PLOT_ROOT",
    "REPORT_GROUPS",
    "STORED",
    "Plot",
    "Recorder",
    "Recording",
    "RecordingError",
    "Writer",
    "blueprint",
    "check_name",
    "decode_command",
    "default_name",
    "derive_signals",
    "describe_command",
    "deviation_by_group",
    "encode_command",
    "override_log",
    "params_after",
    "plots",
    "read_recording",
    "recording_path",
    "replay_log",
    "replay_recording",
    "salvage",
    "session_figures",
    "write_recording",
]
