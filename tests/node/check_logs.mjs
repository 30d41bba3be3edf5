// Foxglove's own libraries on the twin's logs: opens each MCAP file with @mcap/core's indexed
// reader (CRCs validated, zstd/lz4 through @mcap/support), decodes every message (JSON, or ROS 2
// CDR with @foxglove/rosmsg + @foxglove/rosmsg2-serialization), validates every foxglove.*
// message (JSON or its foxglove_msgs ROS 2 form) against @foxglove/schemas' JSON Schemas, and
// checks that every link of each attached URDF is a child frame on /tf, and no link name is in
// two URDFs (the per-arm prefix).
// Usage: node check_logs.mjs LOG.mcap... ; prints one JSON summary, exit 1 on any problem.
import { readFile } from "node:fs/promises";
import { McapIndexedReader } from "@mcap/core";
import { loadDecompressHandlers } from "@mcap/support";
import { parse } from "@foxglove/rosmsg";
import { MessageReader } from "@foxglove/rosmsg2-serialization";
import jsonschemaModule from "@foxglove/schemas/jsonschema.js";
import AjvModule from "ajv";

const jsonschemas = jsonschemaModule;
const Ajv = AjvModule.default ?? AjvModule;

const ajv = new Ajv({ strict: false, allErrors: false });
const validators = new Map();
const text = new TextDecoder();

function validator(name) {
  if (!validators.has(name)) {
    const schema = jsonschemas[name];
    validators.set(name, schema ? ajv.compile(schema) : null);
  }
  return validators.get(name);
}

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

function foxgloveName(schemaName) {
  if (schemaName.startsWith("foxglove.")) return schemaName.slice("foxglove.".length);
  if (schemaName.startsWith("foxglove_msgs/msg/")) return schemaName.slice("foxglove_msgs/msg/".length);
  return null;
}

async function check(path) {
  const buf = await readFile(path);
  const readable = {
    size: async () => BigInt(buf.length),
    read: async (offset, size) => buf.subarray(Number(offset), Number(offset + size)),
  };
  const decompressHandlers = await loadDecompressHandlers();
  const reader = await McapIndexedReader.Initialize({ readable, decompressHandlers });
  const out = { messages: 0, validated: {}, decoded: {}, problems: [], links: 0, urdfs: [] };
  const decoders = new Map();
  const children = new Set();
  const described = new Map();
  for await (const msg of reader.readMessages({ validateCrcs: true })) {
    out.messages += 1;
    const channel = reader.channelsById.get(msg.channelId);
    const schema = reader.schemasById.get(channel.schemaId);
    if (!decoders.has(channel.id)) decoders.set(channel.id, decoderFor(schema, channel.messageEncoding));
    let value;
    try {
      value = decoders.get(channel.id)(msg.data);
    } catch (err) {
      out.problems.push(`${channel.topic}: cannot decode (${err.message})`);
      continue;
    }
    out.decoded[schema.name] = (out.decoded[schema.name] ?? 0) + 1;
    const name = foxgloveName(schema.name);
    if (name !== null) {
      const validate = validator(name);
      if (validate === null) out.problems.push(`${channel.topic}: no Foxglove JSON Schema ${name}`);
      else if (!validate(value)) {
        out.problems.push(`${channel.topic}: not a valid ${name}: ${ajv.errorsText(validate.errors)}`);
      } else out.validated[name] = (out.validated[name] ?? 0) + 1;
    }
    if (channel.topic === "/tf") for (const t of value.transforms) children.add(t.child_frame_id);
    if (channel.topic.endsWith("/robot_description")) described.set(channel.topic, value.data);
  }
  const owner = new Map(); // link -> the URDF that has it: two arms never share a frame
  for await (const a of reader.readAttachments({ validateCrcs: true })) {
    const urdf = text.decode(a.data);
    out.urdfs.push(a.name);
    const arm = a.name.replace(/\.urdf$/, "");
    if (described.get(`/robot/${arm}/robot_description`) !== urdf) {
      out.problems.push(`${a.name}: /robot/${arm}/robot_description does not carry it`);
    }
    for (const m of urdf.matchAll(/<link name="([^"]+)"/g)) {
      out.links += 1;
      if (!children.has(m[1])) out.problems.push(`${a.name}: link ${m[1]} is no child frame on /tf`);
      if (owner.has(m[1])) out.problems.push(`${a.name}: link ${m[1]} is in ${owner.get(m[1])} too`);
      owner.set(m[1], a.name);
    }
  }
  return out;
}

const result = {};
let bad = false;
for (const path of process.argv.slice(2)) {
  try {
    result[path] = await check(path);
  } catch (err) {
    result[path] = { problems: [`cannot read: ${err.message}`] };
  }
  bad ||= result[path].problems.length > 0;
}
console.log(JSON.stringify(result));
process.exit(bad ? 1 : 0);
