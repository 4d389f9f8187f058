"""Suites: the suite file (spec), its cache plan, engines, the per-drive units, the report and the nightly gate."""
