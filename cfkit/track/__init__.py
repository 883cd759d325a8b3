"""Tracking: the observer's visual-servo controller (`servo`), the Python twin of the STM32 app's core."""
