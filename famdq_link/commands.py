"""Registry of `famdq` subcommands.

Each entry is a function `register(subparsers)` that adds one subcommand and sets
`handler=` to a function `(args) -> exit code`. Add a subcommand only when it works.
Keep the import of heavy modules (mujoco, rerun) inside the handlers so `famdq --help` is fast.
"""

REGISTRY: list = []

from famdq_tools.params_cmd import register as _register_params  # noqa: E402  (H6: famdq params)
REGISTRY.append(_register_params)

from famdq_link.fly import register as _register_fly  # noqa: E402  (H7a)
REGISTRY.append(_register_fly)

from famdq_tools.bench import register as _register_bench  # noqa: E402  (H1: famdq bench)
REGISTRY.append(_register_bench)

from famdq_sitl.run_cmd import register as _register_run  # noqa: E402  (lead: famdq run)
REGISTRY.append(_register_run)

from famdq_link.telemetry.replay import register as _register_replay  # noqa: E402  (H8: famdq replay)
REGISTRY.append(_register_replay)

from famdq_sitl.serve import register as _register_sitl  # noqa: E402  (lead: famdq sitl serve)
REGISTRY.append(_register_sitl)

from famdq_tools.report import register as _register_report  # noqa: E402  (H9: famdq report; imports H9's bench figures)
REGISTRY.append(_register_report)
