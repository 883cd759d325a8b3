from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from cfkit.record.generate import GenerateConfig, generate


@pytest.fixture(scope="session")
def recordings(tmp_path_factory) -> Path:
    """Four short simulated sequences; 15 fps so that frames fall between the 100 Hz motion-capture samples."""
    out = tmp_path_factory.mktemp("recordings")
    generate(GenerateConfig(out=out, sequences=4, duration_s=8.0, fps=15.0, seed=5))
    return out


def rewrite(source: Path, destination: Path, keep) -> int:
    """Copy a recording, keeping the messages for which `keep(topic, log_time_ns)` is true; returns dropped count."""
    dropped = 0
    with open(source, "rb") as f, open(destination, "wb") as out:
        reader = make_reader(f)
        writer = Writer(out)
        writer.start()
        for record in reader.iter_metadata():
            writer.add_metadata(record.name, dict(record.metadata))
        schemas, channels = {}, {}
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            if not keep(channel.topic, message.log_time):
                dropped += 1
                continue
            if schema.id not in schemas:
                schemas[schema.id] = writer.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in channels:
                channels[channel.id] = writer.register_channel(channel.topic, channel.message_encoding,
                                                               schemas[schema.id])
            writer.add_message(channels[channel.id], message.log_time, message.data, message.publish_time,
                               message.sequence)
        writer.finish()
    return dropped
