"""docs/foxglove-layout.json, the layout docs/viz.md tells Foxglove users to import, names only what the recording
contract writes: a renamed topic or field fails here instead of leaving an empty panel."""

import json
import re
from pathlib import Path

from cfkit.io import recording as rec

LAYOUT = Path(__file__).resolve().parents[2] / "docs" / "foxglove-layout.json"
PANEL_TYPES = {"Image", "3D", "Plot", "RawMessages", "Tab"}
# A message path: the topic, then optional `{field==value}` filters and a `.field` (Foxglove's syntax).
MESSAGE_PATH = re.compile(r"^(/[\w/]+)((?:\{\w+==\w+\})*)(?:\.(\w+))?$")


def load() -> dict:
    return json.loads(LAYOUT.read_text())


def panels_in(node, config: dict) -> list[str]:
    """The panel ids a layout tree shows, those inside tab panels included."""
    if isinstance(node, str):
        tabs = config[node].get("tabs", [])
        return [node, *(panel for tab in tabs for panel in panels_in(tab["layout"], config))]
    return panels_in(node["first"], config) + panels_in(node["second"], config)


def named_paths(value) -> list[str]:
    """Every string (key or value) in a panel's config that starts with `/`: topics and message paths."""
    if isinstance(value, dict):
        return [p for key, item in value.items() for p in [*named_paths(key), *named_paths(item)]]
    if isinstance(value, list):
        return [p for item in value for p in named_paths(item)]
    return [value] if isinstance(value, str) and value.startswith("/") else []


def test_the_layout_is_a_foxglove_layout_and_shows_each_panel_once():
    layout = load()
    assert {"configById", "layout", "globalVariables", "userNodes", "playbackConfig"} <= set(layout)
    config = layout["configById"]
    shown = panels_in(layout["layout"], config)
    assert sorted(shown) == sorted(config)  # each configured panel appears, once
    assert {panel.split("!")[0] for panel in config} == PANEL_TYPES
    image = config["Image!camera"]["imageMode"]
    assert image["imageTopic"] == rec.TOPIC_IMAGE and image["calibrationTopic"] == rec.TOPIC_CALIBRATION
    assert set(image["annotations"]) == {rec.TOPIC_TRUTH_ANNOTATIONS, rec.TOPIC_PREDICTION_ANNOTATIONS}
    assert {rec.TOPIC_MOCAP_TF, rec.TOPIC_TF} <= set(config["3D!world"]["topics"])


def test_every_topic_and_field_the_layout_names_is_one_the_recording_writes():
    config = load()["configById"]
    paths = [path for panel in config.values() for path in named_paths(panel)]
    plotted = {path["value"] for panel, settings in config.items() if panel.startswith("Plot!")
               for path in settings["paths"]}
    assert {rec.TOPIC_LED, rec.setpoint_topic("target"), rec.telemetry_topic("observer")} <= {
        MESSAGE_PATH.match(p).group(1) for p in plotted}
    for path in paths:
        match = MESSAGE_PATH.match(path)
        assert match, f"{path} is not a message path"
        topic, filters, field = match.groups()
        assert topic in rec.SCHEMAS, f"the layout names {topic}, which no recording has"
        fields = rec.SCHEMAS[topic].DESCRIPTOR.fields_by_name
        for name in [*re.findall(r"\{(\w+)==", filters), *([field] if field else [])]:
            assert name in fields, f"{path}: {rec.SCHEMAS[topic].DESCRIPTOR.full_name} has no field {name}"
    assert len(paths) > 15
