// Decodes recorded CDR messages the way Foxglove's readers do: the channel's ros2msg schema text parsed
// by @foxglove/rosmsg (ros2 mode), the payload read by @foxglove/rosmsg2-serialization's MessageReader.
// Input (argv[2]): JSON [{topic, schema_name, schema_text, payloads: [base64, ...]}]. Output: a JSON summary
// per topic on stdout (count, first and last message, and for MarkerArrays in how many messages each
// namespace appears); exit 1 (with the reason on stderr) when a schema does not parse or a payload does
// not decode.
"use strict";
const fs = require("fs");
const { parse } = require("@foxglove/rosmsg");
const { MessageReader } = require("@foxglove/rosmsg2-serialization");

function summarise(schemaName, msg) {
  if (schemaName === "visualization_msgs/msg/MarkerArray") {
    return {
      markers: msg.markers.map((m) => ({
        ns: m.ns, id: m.id, type: m.type, action: m.action, frame_id: m.header.frame_id,
        stamp: [m.header.stamp.sec, m.header.stamp.nanosec], points: m.points.length,
        first_point: m.points.length ? [m.points[0].x, m.points[0].y, m.points[0].z] : null,
        scale: [m.scale.x, m.scale.y, m.scale.z], color: [m.color.r, m.color.g, m.color.b, m.color.a],
        orientation: [m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z, m.pose.orientation.w],
      })),
    };
  }
  if (schemaName === "tf2_msgs/msg/TFMessage") {
    return {
      transforms: msg.transforms.map((t) => ({
        parent: t.header.frame_id, child: t.child_frame_id,
        translation: [t.transform.translation.x, t.transform.translation.y, t.transform.translation.z],
        rotation: [t.transform.rotation.x, t.transform.rotation.y, t.transform.rotation.z, t.transform.rotation.w],
      })),
    };
  }
  return { fields: Object.keys(msg) };
}

const channels = JSON.parse(fs.readFileSync(process.argv[2], "utf8"));
const out = {};
for (const ch of channels) {
  let reader;
  try {
    reader = new MessageReader(parse(ch.schema_text, { ros2: true }));
  } catch (err) {
    console.error(`${ch.topic}: schema ${ch.schema_name} does not parse: ${err.message}`);
    process.exit(1);
  }
  const decoded = [];
  ch.payloads.forEach((b64, i) => {
    try {
      decoded.push(reader.readMessage(Buffer.from(b64, "base64")));
    } catch (err) {
      console.error(`${ch.topic}: message ${i} does not decode: ${err.message}`);
      process.exit(1);
    }
  });
  const nsCounts = {};
  if (ch.schema_name === "visualization_msgs/msg/MarkerArray") {
    for (const msg of decoded) {
      for (const ns of new Set(msg.markers.map((m) => m.ns))) nsCounts[ns] = (nsCounts[ns] || 0) + 1;
    }
  }
  out[ch.topic] = {
    schema_name: ch.schema_name, count: decoded.length, ns_counts: nsCounts,
    first: decoded.length ? summarise(ch.schema_name, decoded[0]) : null,
    last: decoded.length ? summarise(ch.schema_name, decoded[decoded.length - 1]) : null,
  };
}
process.stdout.write(JSON.stringify(out));
