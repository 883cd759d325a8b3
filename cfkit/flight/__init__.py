"""The two-drone flight platform: links, checks before flight, safety, streams, control and the mission runner."""
