"""Data collection: flight plans, LED schedules, the session loop shared by simulated and real recording."""
