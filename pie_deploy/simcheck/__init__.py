"""Proving a policy in MuJoCo: trial specs, the trial run and monitor, suites, randomisation, summaries and reports."""
