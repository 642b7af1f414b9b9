"""Capture: plans, the sequence engine, per-shot gates, coverage, the session store and the stage
reference a session keeps."""
