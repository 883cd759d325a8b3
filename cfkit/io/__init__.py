"""Ports (the small interfaces recording and tracking depend on), their value types, and real adapters."""
