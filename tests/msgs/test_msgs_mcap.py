"""Real MCAP files: our schema text and payloads, read back with mcap_ros2's decoder."""

from __future__ import annotations

import numpy as np
from mcap.reader import make_reader
from mcap.writer import Writer as McapWriter
from mcap_ros2.decoder import DecoderFactory
from mcap_ros2.writer import Writer as Ros2Writer

from softtwin import msgs


def test_mcap_file_with_our_schemas_and_payloads(tmp_path, test_registry, helpers):
    rng = np.random.default_rng(11)
    path = tmp_path / "all.mcap"
    sent: dict[str, list] = {}
    with open(path, "wb") as f:
        w = McapWriter(f)
        w.start(profile="ros2", library="softtwin-test")
        for i, t in enumerate(test_registry.type_names()):
            schema_id = w.register_schema(t, "ros2msg", test_registry.schema_text(t).encode())
            channel = w.register_channel(f"/topic/{i}", "cdr", schema_id)
            for k in range(3):
                msg = helpers.random_message(test_registry, t, rng, empty=(k == 0))
                sent.setdefault(t, []).append(msg)
                w.add_message(channel, log_time=k, publish_time=k, data=test_registry.encode(t, msg), sequence=k)
        w.finish()
    got: dict[str, list] = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=False):
            assert schema.encoding == "ros2msg" and channel.message_encoding == "cdr"
            got.setdefault(schema.name, []).append((helpers.from_ros(decoded), message.data))
    assert sorted(got) == sorted(sent)
    for t, items in got.items():
        assert len(items) == 3
        for msg, (decoded, raw) in zip(sent[t], items):
            helpers.assert_same(decoded, msg, t)
            helpers.assert_same(test_registry.decode(t, raw), msg, t)


def test_mcap_ros2_writer_accepts_our_schema(tmp_path, registry, helpers):
    path = tmp_path / "ros2.mcap"
    rng = np.random.default_rng(12)
    msg = helpers.random_message(registry, msgs.ARMATURE_POSE, rng)
    with Ros2Writer(str(path)) as w:
        schema = w.register_msgdef(msgs.ARMATURE_POSE, registry.schema_text(msgs.ARMATURE_POSE))
        w.write_message("/armature", schema, helpers.to_plain(msg), log_time=1, publish_time=1)
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        (_, _, message, decoded), = list(reader.iter_decoded_messages())
    assert message.data == registry.encode(msgs.ARMATURE_POSE, msg)
    helpers.assert_same(helpers.from_ros(decoded), msg)
