"""The synthetic sample logs, shipped with the package as ``sysid.sample_logs`` (data only)."""
