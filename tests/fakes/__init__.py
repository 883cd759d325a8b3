"""In-memory doubles of the ports the flight platform uses (`cfkit.io.ports`, `cfkit.flight.clock`), so that the
flight's, the safety's and the tracking's logic can be tested without sockets, threads or wall time."""
