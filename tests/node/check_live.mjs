// Foxglove's published client library (@foxglove/ws-protocol) on `twin replay --foxglove`:
// connects under each subprotocol name given, subscribes to /tf, decodes its first message with
// Foxglove's ROS 2 deserializer and validates it against @foxglove/schemas' JSON Schema.
// Usage: node check_live.mjs ws://127.0.0.1:PORT PROTOCOL... ; prints one JSON line per protocol.
import wsProtocol from "@foxglove/ws-protocol";
import { parse } from "@foxglove/rosmsg";
import { MessageReader } from "@foxglove/rosmsg2-serialization";
import jsonschemas from "@foxglove/schemas/jsonschema.js";
import AjvModule from "ajv";
import WebSocket from "ws";

const { FoxgloveClient } = wsProtocol;
const Ajv = AjvModule.default ?? AjvModule;
const validate = new Ajv({ strict: false }).compile(jsonschemas.FrameTransforms);
const text = new TextDecoder();

function once(url, protocol) {
  return new Promise((resolve, reject) => {
    const ws = new WebSocket(url, [protocol]);
    const client = new FoxgloveClient({ ws });
    const channels = [];
    let sub = null;
    const timer = setTimeout(() => reject(new Error(`${protocol}: no /tf message in 20 s`)), 20000);
    const done = (value) => {
      clearTimeout(timer);
      client.close();
      resolve(value);
    };
    client.on("error", (err) => reject(new Error(`${protocol}: ${err?.message ?? err}`)));
    client.on("close", (ev) => {
      if (sub === null) reject(new Error(`${protocol}: closed before /tf (${ev?.code ?? ""})`));
    });
    client.on("advertise", (list) => {
      channels.push(...list);
      const tf = list.find((c) => c.topic === "/tf");
      if (tf && sub === null) {
        const reader = new MessageReader(parse(tf.schema, { ros2: true }), { timeType: "sec,nsec" });
        sub = { id: client.subscribe(tf.id), reader };
      }
    });
    client.on("message", ({ subscriptionId, data }) => {
      if (sub === null || subscriptionId !== sub.id) return;
      const msg = sub.reader.readMessage(data);
      done({
        protocol,
        selected: ws.protocol,
        valid: validate(msg),
        frames: msg.transforms.map((t) => [t.parent_frame_id, t.child_frame_id]),
        channels: channels.map((c) => [c.topic, c.schemaName, c.encoding]),
      });
    });
  });
}

const [url, ...protocols] = process.argv.slice(2);
let bad = false;
for (const protocol of protocols) {
  try {
    const r = await once(url, protocol);
    bad ||= !r.valid || r.selected !== protocol;
    console.log(JSON.stringify(r));
  } catch (err) {
    bad = true;
    console.log(JSON.stringify({ protocol, error: err.message }));
  }
}
process.exit(bad ? 1 : 0);
