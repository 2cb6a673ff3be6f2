#!/usr/bin/env node
// Independent reader of mitas episode files: @mcap/core (indexed reader, zstd and lz4 via
// @foxglove/wasm-zstd and @foxglove/wasm-lz4) + protobufjs, the stack Foxglove itself uses.
// No Python involved.
//
// Usage: node tests/js/decode.mjs FILE.mcap  > summary.json
//
// Every message of every channel is decoded with a protobuf type built from the schema embedded
// in the file (a FileDescriptorSet, via protobufjs/ext/descriptor); nothing is hard-coded about
// the message layouts except the checks that are reported. Times are int nanoseconds printed as
// decimal strings (they exceed 2^53). Exit status: 0 = every message decoded, 1 = any failure.

import { open } from "node:fs/promises";
import { createHash } from "node:crypto";
import { McapIndexedReader } from "@mcap/core";
import decompressLz4 from "@foxglove/wasm-lz4";
import * as zstd from "@foxglove/wasm-zstd";
import protobuf from "protobufjs";
import descriptor from "protobufjs/ext/descriptor/index.js";

/** IReadable over a file handle (random access, as @mcap/core wants). */
class FileReadable {
  constructor(handle, size) {
    this.handle = handle;
    this.fileSize = size;
  }
  async size() {
    return BigInt(this.fileSize);
  }
  async read(offset, length) {
    const n = Number(length);
    const buf = new Uint8Array(n);
    let done = 0;
    while (done < n) {
      const { bytesRead } = await this.handle.read(buf, done, n - done, Number(offset) + done);
      if (bytesRead === 0) throw new Error(`short read at ${offset} (+${done} of ${n})`);
      done += bytesRead;
    }
    return buf;
  }
}

const toBig = (v) => (v === undefined || v === null ? 0n : BigInt(v.toString()));
const stampNs = (ts) => (ts ? toBig(ts.seconds) * 1_000_000_000n + toBig(ts.nanos) : 0n);
// protobufjs gives an absent bytes field as [] (proto3 default), a present one as a Uint8Array.
const bytesOf = (v) => (v instanceof Uint8Array ? v : Uint8Array.from(v ?? []));
const num = (v) => (Number.isFinite(v) ? v : v === undefined ? 0 : String(v)); // NaN -> "NaN"

/** Width and height from a JPEG's first SOFn marker (baseline/progressive), or null. */
function jpegSize(b) {
  if (b.length < 4 || b[0] !== 0xff || b[1] !== 0xd8) return null;
  let i = 2;
  while (i + 9 < b.length) {
    if (b[i] !== 0xff) return null;
    const marker = b[i + 1];
    const len = (b[i + 2] << 8) | b[i + 3];
    const isSof = marker >= 0xc0 && marker <= 0xcf && ![0xc4, 0xc8, 0xcc].includes(marker);
    if (isSof) return { height: (b[i + 5] << 8) | b[i + 6], width: (b[i + 7] << 8) | b[i + 8] };
    i += 2 + len;
  }
  return null;
}

/** Read one numeric PointCloud field of point k (PackedElementField.NumericType names). */
const READERS = {
  UINT8: (v, o) => BigInt(v.getUint8(o)),
  INT8: (v, o) => BigInt(v.getInt8(o)),
  UINT16: (v, o) => BigInt(v.getUint16(o, true)),
  INT16: (v, o) => BigInt(v.getInt16(o, true)),
  UINT32: (v, o) => BigInt(v.getUint32(o, true)),
  INT32: (v, o) => BigInt(v.getInt32(o, true)),
};

/** Per-topic accumulator: counts, times, and schema-specific decoded checks. */
class TopicStats {
  constructor(channel, schema, type) {
    this.topic = channel.topic;
    this.schema = schema.name;
    this.schemaEncoding = schema.encoding;
    this.messageEncoding = channel.messageEncoding;
    this.channelMetadata = Object.fromEntries(channel.metadata);
    this.type = type;
    this.count = 0;
    this.firstLog = null;
    this.lastLog = null;
    this.firstPublish = null;
    this.lastPublish = null;
    this.logSum = 0n;
    this.stampSum = 0n;
    this.logMonotonic = true;
    this.stampIsPublish = true;
    this.sequenceOk = true;
    this.frameIds = new Set();
    this.hash = createHash("sha256"); // over the payload bytes (image data / event blobs)
    this.checks = {};
    this.rows = []; // small streams: one row of decoded values per message
  }

  add(msg) {
    const decoded = this.type.decode(msg.data);
    const stamp = stampNs(decoded.timestamp);
    if (this.count === 0) {
      this.firstLog = msg.logTime;
      this.firstPublish = msg.publishTime;
    } else if (msg.logTime <= this.lastLog) {
      this.logMonotonic = false;
    }
    if (msg.sequence !== this.count) this.sequenceOk = false;
    if (stamp !== msg.publishTime) this.stampIsPublish = false;
    this.lastLog = msg.logTime;
    this.lastPublish = msg.publishTime;
    this.logSum += msg.logTime;
    this.stampSum += stamp;
    this.count += 1;
    this.frameIds.add(decoded.frame_id ?? decoded.frameId ?? "");
    const handler = HANDLERS[this.schema];
    if (handler) handler(this, decoded, stamp);
  }

  toJSON() {
    return {
      topic: this.topic,
      schema: this.schema,
      schema_encoding: this.schemaEncoding,
      message_encoding: this.messageEncoding,
      channel_metadata: this.channelMetadata,
      count: this.count,
      first_log_time: String(this.firstLog ?? 0n),
      last_log_time: String(this.lastLog ?? 0n),
      first_publish_time: String(this.firstPublish ?? 0n),
      last_publish_time: String(this.lastPublish ?? 0n),
      log_time_sum: String(this.logSum),
      stamp_sum: String(this.stampSum),
      log_time_monotonic: this.logMonotonic,
      stamp_equals_publish_time: this.stampIsPublish,
      sequence_contiguous: this.sequenceOk,
      frame_ids: [...this.frameIds].sort(),
      payload_sha256: this.hash.digest("hex"),
      checks: this.checks,
      rows: this.rows,
    };
  }
}

const setAdd = (obj, key, value) => {
  obj[key] ??= [];
  if (!obj[key].includes(value)) obj[key].push(value);
};

const HANDLERS = {
  "foxglove.CompressedImage": (s, m) => {
    const data = bytesOf(m.data);
    s.hash.update(data);
    const c = s.checks;
    setAdd(c, "formats", m.format);
    const size = jpegSize(data);
    setAdd(c, "jpeg_sizes", size ? `${size.width}x${size.height}` : "unparsable");
    const soiEoi = data[0] === 0xff && data[1] === 0xd8 && data.at(-2) === 0xff && data.at(-1) === 0xd9;
    c.all_soi_eoi = (c.all_soi_eoi ?? true) && soiEoi;
    c.total_bytes = (c.total_bytes ?? 0) + data.length;
    c.min_bytes = Math.min(c.min_bytes ?? Infinity, data.length);
    c.max_bytes = Math.max(c.max_bytes ?? 0, data.length);
    s.rows.push(data.length);
  },
  "foxglove.RawImage": (s, m) => {
    const c = s.checks;
    const data = bytesOf(m.data);
    s.hash.update(data);
    setAdd(c, "sizes", `${m.width}x${m.height}`);
    setAdd(c, "encodings", m.encoding);
    setAdd(c, "steps", m.step);
    c.all_data_len_ok = (c.all_data_len_ok ?? true) && data.length === m.height * m.step;
    c.total_bytes = (c.total_bytes ?? 0) + data.length;
    let sum = 0;
    for (let i = 0; i < data.length; i++) sum += data[i];
    c.pixel_sum = (c.pixel_sum ?? 0) + sum;
  },
  "foxglove.PointCloud": (s, m, stamp) => {
    const c = s.checks;
    const enumType = s.type.lookupEnum("foxglove.PackedElementField.NumericType");
    const fields = m.fields.map((f) => ({
      name: f.name,
      offset: f.offset,
      type: enumType.valuesById[f.type],
    }));
    const layout = JSON.stringify(fields);
    setAdd(c, "layouts", layout);
    setAdd(c, "point_strides", m.point_stride);
    c.pose_set = (c.pose_set ?? true) && Boolean(m.pose && m.pose.position && m.pose.orientation);
    const stride = m.point_stride;
    const data = bytesOf(m.data);
    const n = stride > 0 ? Math.floor(data.length / stride) : 0;
    c.all_blob_multiple = (c.all_blob_multiple ?? true) && stride > 0 && data.length % stride === 0;
    s.hash.update(data);
    c.points = (c.points ?? 0) + n;
    const view = new DataView(data.buffer, data.byteOffset, data.byteLength);
    c.field_sums ??= {};
    c.t_abs_sum ??= "0";
    let tAbsSum = BigInt(c.t_abs_sum);
    for (const f of fields) {
      const read = READERS[f.type];
      if (!read) throw new Error(`PointCloud field ${f.name}: unsupported type ${f.type}`);
      let sum = 0n;
      for (let k = 0; k < n; k++) sum += read(view, k * stride + f.offset);
      c.field_sums[f.name] = String(BigInt(c.field_sums[f.name] ?? "0") + sum);
    }
    // Absolute event time, ns: format 2 splits the int64 into t_lo (u32) and t_hi (i32);
    // format 1 stores t as microseconds after the stamp floored to a whole microsecond.
    const byName = Object.fromEntries(fields.map((f) => [f.name, f]));
    const lo = byName.t_lo, hi = byName.t_hi, rel = byName.t;
    for (let k = 0; k < n; k++) {
      let tAbs;
      if (lo && hi) {
        const at = k * stride;
        tAbs = READERS[lo.type](view, at + lo.offset) + (READERS[hi.type](view, at + hi.offset) << 32n);
      } else if (rel) {
        tAbs = (stamp / 1000n) * 1000n + READERS[rel.type](view, k * stride + rel.offset) * 1000n;
      } else {
        throw new Error("PointCloud has no event time fields");
      }
      tAbsSum += tAbs;
      if (c.t_abs_min === undefined || tAbs < BigInt(c.t_abs_min)) c.t_abs_min = String(tAbs);
      if (c.t_abs_max === undefined || tAbs > BigInt(c.t_abs_max)) c.t_abs_max = String(tAbs);
    }
    c.t_abs_sum = String(tAbsSum);
    c.empty_packets = (c.empty_packets ?? 0) + (n === 0 ? 1 : 0);
  },
  "foxglove.PoseInFrame": (s, m) => {
    const p = m.pose?.position ?? {};
    const q = m.pose?.orientation ?? {};
    s.rows.push([p.x ?? 0, p.y ?? 0, p.z ?? 0, q.x ?? 0, q.y ?? 0, q.z ?? 0, q.w ?? 0].map(num));
  },
  "mitas.v1.Action": (s, m) => {
    s.rows.push([m.dx ?? 0, m.dy ?? 0, m.dz ?? 0, m.dyaw ?? 0].map(num));
  },
  "mitas.v1.Gripper": (s, m) => {
    s.rows.push([num(m.width ?? 0), num(m.force ?? 0), Boolean(m.closed)]);
  },
};

/** A protobuf Type for a channel's schema, built from its embedded FileDescriptorSet. */
function typeFromSchema(schema, cache) {
  if (cache.has(schema.id)) return cache.get(schema.id);
  if (schema.encoding !== "protobuf") {
    throw new Error(`schema ${schema.name}: encoding ${schema.encoding}, expected protobuf`);
  }
  const fds = descriptor.FileDescriptorSet.decode(schema.data);
  const root = protobuf.Root.fromDescriptor(fds);
  const type = root.lookupType(schema.name);
  cache.set(schema.id, type);
  return type;
}

async function main(path) {
  await zstd.isLoaded;
  await decompressLz4.isLoaded;
  const handle = await open(path, "r");
  try {
    const { size } = await handle.stat();
    const reader = await McapIndexedReader.Initialize({
      readable: new FileReadable(handle, size),
      decompressHandlers: {
        zstd: (buffer, decompressedSize) => zstd.decompress(buffer, Number(decompressedSize)),
        lz4: (buffer, decompressedSize) => decompressLz4(buffer, Number(decompressedSize)),
      },
    });
    const types = new Map();
    const topics = new Map();
    for (const channel of reader.channelsById.values()) {
      const schema = reader.schemasById.get(channel.schemaId);
      if (!schema) throw new Error(`channel ${channel.topic}: schema ${channel.schemaId} missing`);
      topics.set(channel.id, new TopicStats(channel, schema, typeFromSchema(schema, types)));
    }
    let total = 0;
    for await (const msg of reader.readMessages({ validateCrcs: true })) {
      const stats = topics.get(msg.channelId);
      if (!stats) throw new Error(`message on unknown channel ${msg.channelId}`);
      stats.add(msg);
      total += 1;
    }
    const metadata = {};
    for await (const record of reader.readMetadata()) {
      metadata[record.name] = Object.fromEntries(record.metadata);
    }
    const attachments = [];
    for await (const a of reader.readAttachments({ validateCrcs: true })) {
      const png = a.data.length > 8 && a.data[0] === 0x89 && a.data[1] === 0x50;
      attachments.push({ name: a.name, media_type: a.mediaType, bytes: a.data.length, png });
    }
    const statistics = reader.statistics;
    const out = {
      file: path,
      profile: reader.header.profile,
      library: reader.header.library,
      message_count: total,
      statistics_message_count: statistics ? String(statistics.messageCount) : null,
      chunk_count: reader.chunkIndexes.length,
      chunk_compressions: [...new Set(reader.chunkIndexes.map((c) => c.compression))].sort(),
      topics: Object.fromEntries([...topics.values()].map((s) => [s.topic, s.toJSON()])),
      metadata,
      attachments,
    };
    process.stdout.write(JSON.stringify(out, null, 1) + "\n");
  } finally {
    await handle.close();
  }
}

if (process.argv.length !== 3) {
  process.stderr.write("usage: node decode.mjs FILE.mcap\n");
  process.exit(2);
}
main(process.argv[2]).catch((err) => {
  process.stderr.write(`decode.mjs: ${process.argv[2]}: ${err?.stack ?? err}\n`);
  process.exit(1);
});
