"""pipeline: start the bag replay and the perception nodes as separate processes from ONE
YAML file - what a launch file would do (the `launch` package is not available here).

    ros2 run cmlf_ros pipeline [--config PIPELINE.yaml] [--bag BAG] [--rate R]
        [--record OUTPUT] [--record-topics T ...] [--no-record] [--disable NAME ...]
        [--grace-period S] [--dry-run]

The YAML (default: share/cmlf_ros/config/pipeline.yaml, or src/cmlf_ros/config in the
source tree) has two top-level sections::

    pipeline:
      grace_period: 3.0          # s the nodes get to flush after the replay ends (at most)
      flush:                     # optional: stop earlier, once these topics are quiet
                                 #   {topics: [...], idle: S, min_messages: N (default 1)}
        topics: [/object_properties]
        idle: 2.0                # s without a message (counted from the replay's end)
        complete_topic: /object_properties   # optional: once this topic has had one message per
        settle: 1.0              # filter step of the bag (counted from its /gripper/action), s of
                                 # quiet that are enough (the default: idle, i.e. off)
      shutdown_timeout: 5.0      # s per step of SIGINT -> SIGTERM -> SIGKILL
      startup_timeout: 30.0      # s to wait for every node to appear in the ROS graph (and the
                                 # recorder to subscribe) before the replay starts anyway
      startup_delay: 0.5         # s between that and starting the replay
      dds_profile: fastdds.xml   # optional Fast DDS XML profile (relative to this YAML), exported
                                 # to every child as FASTRTPS_DEFAULT_PROFILES_FILE unless set
      env: {MALLOC_TRIM_THRESHOLD_: 1073741824}   # optional: exported to every child unless set
      replay:
        bag: bags/episode_000    # relative paths are relative to the current directory
        rate: 1.0                # 0 = max rate
        wait_for_subscribers: [/tactile/left/state]   # optional, see replay --help (TOPIC:N = N subscribers)
        wait_for_clock: true     # default: also wait for /clock:N, N = processes on use_sim_time
        qos_overrides: replay_qos_lossless.yaml   # optional; relative to this YAML file
        args: [--delay, "1.0"]   # any further replay options
      record:
        enabled: false
        output: runs/pipeline_bag
        topics: [/object_properties]
        overwrite: true
        args: []
      nodes:                     # started in this order, before the replay
        - name: superquadric_node          # process label, and the ROS node name (__node)
          package: cmlf_ros                # ros2 run <package> <executable>
          executable: superquadric_node
          required: true                   # it dying makes the pipeline fail (default)
          enabled: true
          args: []                         # extra command-line arguments
          remappings: {}                   # {from: to} -> -r from:=to
          # or: command: [python3, my_script.py, --ros-args, --params-file, "{params_file}"]
          #     (used as is; "{params_file}" and "{name}" are substituted), with
          #     node_name: my_node   (optional: the ROS node to wait for before the replay)
    parameters:                  # ROS 2 params-file content, passed with --params-file
      /**:                       # to every process (replay and record included)
        ros__parameters:
          use_sim_time: true
      superquadric_node:
        ros__parameters: {...}

Executables are found like ``ros2 run`` does (``<prefix>/lib/<package>/<exe>`` of the
ament index on AMENT_PREFIX_PATH); a package that is not installed is run from the
source tree through the console_scripts of ``src/<package>/setup.py``.

Every line a child prints is prefixed with ``[name]``. Exit codes: 0 the replay
finished and every node shut down after the grace period (or after the flush topics
were quiet for ``flush.idle`` s, or ``flush.settle`` s once ``flush.complete_topic`` had
every step of the bag); 1 a required process (or
the replay) died or failed; 2 configuration error; 130 stopped by SIGINT (Ctrl-C),
143 by SIGTERM - in both cases all children are stopped first (SIGINT to each child's
process group, then SIGTERM, then SIGKILL, ``shutdown_timeout`` apart).

The package: :mod:`.config` (the YAML -> processes and :class:`Settings`), :mod:`.executables`
(``ros2 run``'s lookup, with :mod:`cmlf_ros.tools.ament_index` shared with the ros2 shim),
:mod:`.graph` (the graph watch), :mod:`.flush` (when to stop after the replay),
:mod:`.supervisor` (the processes) and :mod:`.cli`.
"""
from __future__ import annotations

from .cli import build_parser, main
from .config import (
    DDS_PROFILE_ENV,
    PACKAGE,
    REPO,
    ProcSpec,
    Settings,
    apply_dds_profile,
    apply_env,
    build_processes,
    default_config,
    load_config,
)
from .errors import ConfigError
from .executables import resolve_executable, source_entry_point
from .supervisor import run

__all__ = ["DDS_PROFILE_ENV", "PACKAGE", "REPO", "ConfigError", "ProcSpec", "Settings", "apply_dds_profile",
           "apply_env", "build_parser", "build_processes", "default_config", "load_config", "main",
           "resolve_executable", "run", "source_entry_point"]
