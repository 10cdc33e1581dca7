"""Seizure and blowback alarms: calibrated model bands, rules in event time, ISA-18.2 lifecycle."""
