"""Figures of the simulated Crazyflies as stock cflib (through CflibLink) sees them.

Connect time over UDP and in-process, cold (empty TOC cache) and warm; round-trip latency of cflib's pings;
CPU time of a recording-like session (two drones, external poses at 100 Hz, a 20 Hz setpoint stream, the state
log blocks) over UDP with the given datagram loss, and the share of log samples that arrived.
Run: `python benchmarks/crazyflie_link.py [--seconds 5] [--loss 0.1]`.
"""

from __future__ import annotations

import argparse
import logging
import resource
import tempfile
import time

from cfkit.io.crazyflie import CflibLink
from cfkit.sim.crtp_server import CrazyflieService
from cfkit.sim.link_faults import LinkFaults
from cfkit.sim.runtime import SimRuntime
from cfkit.sim.world import SimWorld


def connect_s(uri: str, cache: str) -> float:
    started = time.monotonic()
    link = CflibLink(uri, cache_dir=cache)
    link.open(10.0)
    elapsed = time.monotonic() - started
    link.close()
    return elapsed


def cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=5.0, help="length of the recording-like session")
    parser.add_argument("--loss", type=float, default=0.1, help="datagram loss of the UDP streams")
    args = parser.parse_args()
    logging.basicConfig(level=logging.ERROR)
    world = SimWorld(flying=False)
    with SimRuntime(world) as runtime, CrazyflieService(runtime, base_port=0, namespace="bench") as service, \
            tempfile.TemporaryDirectory() as cache:
        for name, uri in (("udp", service.endpoints()["target"]), ("simlink", service.simlink_uris["target"])):
            cold = connect_s(uri, f"{cache}/{name}")
            warm = connect_s(uri, f"{cache}/{name}")
            print(f"connect {name:8s} cold {cold * 1000:6.0f} ms   warm (TOC cached) {warm * 1000:6.0f} ms")
        for server in service.servers.values():
            server.set_faults(LinkFaults(loss=args.loss))
        links = {role: CflibLink(uri, cache_dir=f"{cache}/udp") for role, uri in service.endpoints().items()}
        for link in links.values():
            link.open(10.0)
        stamps: dict[str, list[int]] = {role: [] for role in links}
        for role, link in links.items():
            link._cf.log.log_blocks[0].data_received_cb.add_callback(
                lambda ts, data, conf, role=role: stamps[role].append(ts))
        for link in links.values():
            link.takeoff(0.6, 1.0)
        time.sleep(1.5)
        for role in stamps:
            stamps[role].clear()
        cpu0, t0, n = cpu_s(), time.monotonic(), 0
        while time.monotonic() - t0 < args.seconds:
            for role, link in links.items():
                drone = getattr(world, role)
                link.send_external_pose(drone.position, drone.quaternion)
            if n % 5 == 0:
                links["observer"].send_position_setpoint([-0.6, 0.0, 0.6], 0.0)
            n += 1
            time.sleep(0.01)
        elapsed = time.monotonic() - t0
        cpu = cpu_s() - cpu0
        latency = [link.stats().latency_ms for link in links.values()]
        links["observer"].send_notify_setpoint_stop()
        for link in links.values():
            link.land(1.0)
        time.sleep(1.5)
        for link in links.values():
            link.close()
    print(f"ping round trip (p95, cflib)     {latency[0]:.1f} ms, {latency[1]:.1f} ms")
    print(f"session CPU, whole process       {100 * cpu / elapsed:.0f} % of one core "
          f"(2 drones, {args.loss:.0%} loss, runtime resyncs {runtime.resyncs})")
    for role, ts in stamps.items():
        # The firmware's own timestamps (ms) say how many samples it sent.
        print(f"state log samples {role:8s}       {len(ts)} of {(ts[-1] - ts[0]) // 50 + 1} arrived")


if __name__ == "__main__":
    main()
