// viz/foxglove_layout.json against the twin's logs, headless: every topic and message path the
// layout names (3D panel topics and URDF layers, Plot and State Transitions paths, the log
// panel's topic) is looked up in each log read with @mcap/core (CRCs validated, messages
// decoded as check_logs.mjs does), and the frames the 3D panel needs (its display frame, the
// grid's frame, every SceneUpdate entity's frame) are looked up on /tf.
// Usage: node check_layout.mjs LAYOUT.json LOG.mcap... ; prints one JSON object:
//   {LOG: {found: [ref...], missing: [ref...], problems: [...]}}, exit 1 when a log cannot be read.
import { readFile } from "node:fs/promises";
import { McapIndexedReader } from "@mcap/core";
import { loadDecompressHandlers } from "@mcap/support";
import { parse } from "@foxglove/rosmsg";
import { MessageReader } from "@foxglove/rosmsg2-serialization";

const text = new TextDecoder();

function decoderFor(schema, encoding) {
  if (encoding === "json") return (data) => JSON.parse(text.decode(data));
  if (encoding === "cdr" && schema.encoding === "ros2msg") {
    const reader = new MessageReader(parse(text.decode(schema.data), { ros2: true }), {
      timeType: "sec,nsec",
    });
    return (data) => reader.readMessage(data);
  }
  throw new Error(`no decoder for ${encoding} / ${schema.encoding}`);
}

// What the layout refers to: [kind, topic, field path ([] for the topic itself), panel].
function references(layout) {
  const refs = [];
  const frames = [];
  const path = (value, panel) => {
    const m = /^(\/[^.[]*)(.*)$/.exec(value);
    if (!m) throw new Error(`${panel}: message path ${value} does not start with a topic`);
    const fields = m[2].split(".").filter((f) => f !== "");
    refs.push({ ref: value, topic: m[1], fields, panel });
  };
  for (const [id, config] of Object.entries(layout.configById)) {
    if (id.startsWith("3D!")) {
      for (const [topic, s] of Object.entries(config.topics ?? {})) {
        if (s.visible !== false) path(topic, id);
      }
      for (const layer of Object.values(config.layers ?? {})) {
        if (layer.layerId === "foxglove.Urdf" && layer.sourceType === "topic") {
          path(`${layer.topic}.data`, id); // std_msgs/String: the URDF text
        }
        if (layer.frameId) frames.push({ ref: `frame ${layer.frameId} (${layer.layerId})`, frame: layer.frameId });
      }
      if (config.followTf) frames.push({ ref: `frame ${config.followTf} (display frame)`, frame: config.followTf });
    } else if (id.startsWith("Plot!") || id.startsWith("StateTransitions!")) {
      for (const p of config.paths ?? []) path(p.value, id);
    } else if (id.startsWith("RosOut!")) {
      path(config.topicToRender, id);
    }
  }
  return { refs, frames };
}

function has(value, fields) {
  let v = value;
  for (const f of fields) {
    if (v === null || typeof v !== "object" || !(f in v)) return false;
    v = v[f];
  }
  return v !== undefined;
}

async function check(path, refs, frames) {
  const buf = await readFile(path);
  const readable = {
    size: async () => BigInt(buf.length),
    read: async (offset, size) => buf.subarray(Number(offset), Number(offset + size)),
  };
  const decompressHandlers = await loadDecompressHandlers();
  const reader = await McapIndexedReader.Initialize({ readable, decompressHandlers });
  const wanted = new Set(refs.map((r) => r.topic));
  const seen = new Set();
  const tfFrames = new Set();
  const entityFrames = new Set();
  const decoders = new Map();
  for await (const msg of reader.readMessages({ validateCrcs: true })) {
    const channel = reader.channelsById.get(msg.channelId);
    const topic = channel.topic;
    if (!wanted.has(topic) && topic !== "/tf") continue;
    if (!decoders.has(channel.id)) {
      decoders.set(channel.id, decoderFor(reader.schemasById.get(channel.schemaId), channel.messageEncoding));
    }
    const value = decoders.get(channel.id)(msg.data);
    if (topic === "/tf") {
      for (const t of value.transforms) tfFrames.add(t.parent_frame_id).add(t.child_frame_id);
    }
    for (const r of refs) if (r.topic === topic && !seen.has(r.ref) && has(value, r.fields)) seen.add(r.ref);
    for (const e of value.entities ?? []) entityFrames.add(e.frame_id);
  }
  const found = [];
  const missing = [];
  for (const r of refs) (seen.has(r.ref) ? found : missing).push(r.ref);
  for (const f of frames) (tfFrames.has(f.frame) ? found : missing).push(f.ref);
  for (const f of entityFrames) (tfFrames.has(f) ? found : missing).push(`frame ${f} (a SceneUpdate entity)`);
  return { found, missing, problems: [] };
}

const [layoutPath, ...logs] = process.argv.slice(2);
const { refs, frames } = references(JSON.parse(await readFile(layoutPath, "utf8")));
const result = {};
let bad = false;
for (const path of logs) {
  try {
    result[path] = await check(path, refs, frames);
  } catch (err) {
    result[path] = { found: [], missing: [], problems: [`cannot read: ${err.message}`] };
    bad = true;
  }
}
console.log(JSON.stringify(result));
process.exit(bad ? 1 : 0);
