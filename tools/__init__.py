"""famdq_tools (folder `tools/`): the operator's tools — parameters, telemetry replay, reports, benchmarks."""
