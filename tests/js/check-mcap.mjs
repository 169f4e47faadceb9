#!/usr/bin/env node
// Check MCAP logs the way Foxglove and Lichtblick open them.
//
//   cd tests/js && npm ci && node check-mcap.mjs RUN.mcap [DIR ...] [--json] [--allow-truncated]
//
// For every file (a directory stands for the *.mcap files under it):
//  1. @mcap/core's McapIndexedReader (what the apps use for a local file) opens it and
//     readMessages() returns every message the file's statistics count, per channel;
//  2. every channel's JSON schema passes the field-type rules of the apps' parser (below);
//     the foxglove.Log channel's schema is the published one (@foxglove/schemas);
//  3. every message is valid JSON and valid against its own channel's schema (ajv, JSON
//     Schema 2020-12).
// A file without a summary (a crash; `hydrod log recover` makes a complete one) fails (1),
// unless --allow-truncated: then it is read with McapStreamReader and checked by 2 and 3.
// Exit status: 0 every file passes, 1 a check failed, 2 bad usage.

import { open, readdir, stat } from "node:fs/promises";
import path from "node:path";
import { isDeepStrictEqual } from "node:util";

import foxgloveJsonSchemas from "@foxglove/schemas/jsonschema.js";
import { McapIndexedReader, McapStreamReader } from "@mcap/core";
import { FileHandleReadable } from "@mcap/nodejs";
import { loadDecompressHandlers } from "@mcap/support";
import Ajv2020 from "ajv/dist/2020.js";

const FOXGLOVE_LOG_SCHEMA = foxgloveJsonSchemas.Log;

// The field-type rules of parseJsonSchema (lichtblick-suite/lichtblick,
// packages/mcap-support/src/parseJsonSchema.ts at commit
// 66adecb99ca4363b1028c750919c9046609f5c85; Foxglove Studio's open-source mcap-support has the
// same rules). No published npm package contains that parser (@lichtblick/mcap-support and
// @foxglove/mcap-support are not on the registry), so its rules are restated here: the schema is
// "type": "object"; each of its properties is either a oneOf whose alternatives all have a
// numeric const (an enum), or has one "type" string: boolean, string (no contentEncoding but
// base64), number, integer, object (these rules, recursively) or array whose items has one of
// those types (a string item without contentEncoding). "null", a list of types or no type is an
// error, and the app drops the channel. hydrod/logs/schemas.py's foxglove_schema_problems is the
// same list in Python.
export function schemaProblems(schema, where = "") {
  const at = (name) => (where ? `${where}.${name}` : name);
  if (schema === null || typeof schema !== "object" || Array.isArray(schema)) {
    return [`${where || "schema"}: not a JSON object`];
  }
  if (schema.type !== "object") {
    return [`${where || "schema"}: expected "type": "object", got ${JSON.stringify(schema.type)}`];
  }
  const problems = [];
  const properties = schema.properties ?? {};
  if (typeof properties !== "object" || Array.isArray(properties)) {
    return [`${where || "schema"}: properties is not an object`];
  }
  for (const [name, field] of Object.entries(properties)) {
    if (field === null || typeof field !== "object") {
      problems.push(`${at(name)}: not a JSON object`);
      continue;
    }
    if (Array.isArray(field.oneOf)) {
      if (!field.oneOf.every((alt) => alt !== null && typeof alt === "object" && typeof alt.const === "number")) {
        problems.push(`${at(name)}: oneOf alternatives must have number values`);
      }
      continue;
    }
    problems.push(...fieldProblems(field, at(name)));
  }
  return problems;
}

function fieldProblems(field, where) {
  switch (field.type) {
    case "boolean":
    case "number":
    case "integer":
      return [];
    case "string":
      return field.contentEncoding === undefined || field.contentEncoding === "base64"
        ? []
        : [`${where}: unsupported contentEncoding ${JSON.stringify(field.contentEncoding)}`];
    case "object":
      return schemaProblems(field, where);
    case "array": {
      const items = field.items;
      if (items === null || typeof items !== "object") {
        return [`${where}: array without an items schema`];
      }
      switch (items.type) {
        case "boolean":
        case "number":
        case "integer":
          return [];
        case "string":
          return items.contentEncoding === undefined
            ? []
            : [`${where}: unsupported contentEncoding for array items`];
        case "object":
          return schemaProblems(items, where);
        default:
          return [`${where}: unsupported type ${JSON.stringify(items.type)} for array items`];
      }
    }
    default:
      return [`${where}: unsupported type ${JSON.stringify(field.type)}`];
  }
}

const MAX_REPORTED = 5; // invalid messages reported per channel

async function mcapFiles(args) {
  const out = [];
  for (const arg of args) {
    let info;
    try {
      info = await stat(arg);
    } catch {
      throw new Error(`${arg}: no such file or directory`);
    }
    if (info.isDirectory()) {
      const entries = await readdir(arg, { recursive: true });
      out.push(...entries.filter((e) => e.endsWith(".mcap")).sort().map((e) => path.join(arg, e)));
    } else {
      out.push(arg);
    }
  }
  return out;
}

class ChannelCheck {
  constructor(ajv, channel, schema) {
    this.topic = channel.topic;
    this.problems = [];
    this.messages = 0;
    this.invalid = 0;
    this.validate = undefined;
    if (channel.messageEncoding !== "json") {
      this.problems.push(`message encoding ${JSON.stringify(channel.messageEncoding)}, not json`);
      return;
    }
    if (schema === undefined || schema.encoding !== "jsonschema") {
      this.problems.push(`schema encoding ${JSON.stringify(schema?.encoding)}, not jsonschema`);
      return;
    }
    let parsed;
    try {
      parsed = JSON.parse(new TextDecoder().decode(schema.data));
    } catch (err) {
      this.problems.push(`schema ${schema.name} is not JSON: ${err.message}`);
      return;
    }
    this.schemaName = schema.name;
    for (const p of schemaProblems(parsed)) {
      this.problems.push(`schema ${schema.name}: ${p}`);
    }
    if (schema.name === "foxglove.Log" && !isDeepStrictEqual(parsed, FOXGLOVE_LOG_SCHEMA)) {
      this.problems.push("schema foxglove.Log differs from @foxglove/schemas' jsonschema Log");
    }
    try {
      this.validate = ajv.compile(parsed);
    } catch (err) {
      this.problems.push(`schema ${schema.name}: ajv cannot compile it: ${err.message}`);
    }
  }

  message(data, index) {
    this.messages += 1;
    let value;
    try {
      value = JSON.parse(new TextDecoder().decode(data));
    } catch (err) {
      this.fail(index, `not JSON: ${err.message}`);
      return;
    }
    if (this.validate !== undefined && !this.validate(value)) {
      const why = this.validate.errors
        .slice(0, 3)
        .map((e) => `${e.instancePath || "/"} ${e.message}`)
        .join("; ");
      this.fail(index, why);
    }
  }

  fail(index, why) {
    this.invalid += 1;
    if (this.invalid <= MAX_REPORTED) {
      this.problems.push(`message ${index}: ${why}`);
    }
  }
}

async function checkIndexed(file, handle, decompressHandlers, ajv, result) {
  const reader = await McapIndexedReader.Initialize({
    readable: new FileHandleReadable(handle),
    decompressHandlers,
  });
  const checks = new Map();
  for (const [id, channel] of reader.channelsById) {
    checks.set(id, new ChannelCheck(ajv, channel, reader.schemasById.get(channel.schemaId)));
  }
  let index = 0;
  for await (const message of reader.readMessages()) {
    const check = checks.get(message.channelId);
    if (check === undefined) {
      result.problems.push(`message ${index} on unknown channel ${message.channelId}`);
    } else {
      check.message(message.data, index);
    }
    index += 1;
  }
  result.messages = index;
  const stats = reader.statistics;
  if (stats === undefined) {
    result.problems.push("no statistics record: cannot tell whether every message was read");
  } else {
    if (stats.messageCount !== BigInt(index)) {
      result.problems.push(`readMessages() returned ${index} of the ${stats.messageCount} messages`);
    }
    for (const [id, count] of stats.channelMessageCounts) {
      const got = checks.get(id)?.messages ?? 0;
      if (BigInt(got) !== count) {
        result.problems.push(`channel ${checks.get(id)?.topic ?? id}: read ${got} of ${count} messages`);
      }
    }
  }
  return checks;
}

async function checkStream(handle, decompressHandlers, ajv, result) {
  const reader = new McapStreamReader({ decompressHandlers, validateCrcs: true });
  const checks = new Map();
  const schemas = new Map();
  let index = 0;
  const buffer = new Uint8Array(1 << 16);
  for (;;) {
    const { bytesRead } = await handle.read(buffer, 0, buffer.length);
    if (bytesRead === 0) {
      break;
    }
    reader.append(buffer.slice(0, bytesRead));
    for (let record; (record = safeNext(reader, result)) !== undefined; ) {
      if (record.type === "Schema") {
        schemas.set(record.id, record);
      } else if (record.type === "Channel" && !checks.has(record.id)) {
        checks.set(record.id, new ChannelCheck(ajv, record, schemas.get(record.schemaId)));
      } else if (record.type === "Message") {
        checks.get(record.channelId)?.message(record.data, index);
        index += 1;
      }
    }
    if (result.stopped) {
      break;
    }
  }
  result.messages = index;
  return checks;
}

function safeNext(reader, result) {
  if (result.stopped) {
    return undefined;
  }
  try {
    return reader.nextRecord();
  } catch (err) {
    result.stopped = `stopped at a damaged record: ${err.message}`;
    return undefined;
  }
}

async function checkFile(file, decompressHandlers, options) {
  const ajv = new Ajv2020({ strict: false, allErrors: true });
  const result = { file, reader: "McapIndexedReader", messages: 0, channels: {}, problems: [] };
  const handle = await open(file, "r");
  try {
    let checks;
    try {
      checks = await checkIndexed(file, handle, decompressHandlers, ajv, result);
    } catch (err) {
      if (!options.allowTruncated) {
        result.problems.push(`McapIndexedReader: ${err.message}`);
        return result;
      }
      result.reader = "McapStreamReader";
      result.note = `not readable by index (${err.message}); read as a stream`;
      checks = await checkStream(handle, decompressHandlers, ajv, result);
    }
    for (const check of checks.values()) {
      result.channels[check.topic] = {
        schema: check.schemaName,
        messages: check.messages,
        invalid: check.invalid,
      };
      for (const p of check.problems) {
        result.problems.push(`${check.topic}: ${p}`);
      }
    }
  } finally {
    await handle.close();
  }
  return result;
}

async function main(argv) {
  const options = { json: false, allowTruncated: false };
  const args = [];
  for (const a of argv) {
    if (a === "--json") options.json = true;
    else if (a === "--allow-truncated") options.allowTruncated = true;
    else if (a === "-h" || a === "--help") {
      console.log("usage: node check-mcap.mjs FILE.mcap|DIR ... [--json] [--allow-truncated]");
      return 0;
    } else if (a.startsWith("-")) {
      console.error(`check-mcap: unknown option ${a}`);
      return 2;
    } else args.push(a);
  }
  if (args.length === 0) {
    console.error("usage: node check-mcap.mjs FILE.mcap|DIR ... [--json] [--allow-truncated]");
    return 2;
  }
  let files;
  try {
    files = await mcapFiles(args);
  } catch (err) {
    console.error(`check-mcap: ${err.message}`);
    return 2;
  }
  if (files.length === 0) {
    console.error(`check-mcap: no .mcap files in ${args.join(" ")}`);
    return 2;
  }
  const decompressHandlers = await loadDecompressHandlers();
  const results = [];
  for (const file of files) {
    results.push(await checkFile(file, decompressHandlers, options));
  }
  const failed = results.filter((r) => r.problems.length > 0);
  if (options.json) {
    console.log(JSON.stringify({ files: results, failed: failed.length }, null, 2));
  } else {
    for (const r of results) {
      const topics = Object.entries(r.channels)
        .map(([t, c]) => `${t} ${c.messages}`)
        .join(", ");
      console.log(`${r.problems.length ? "FAIL" : "ok  "} ${r.file}: ${r.messages} messages (${topics})` +
        (r.note ? ` [${r.note}]` : ""));
      for (const p of r.problems) console.log(`     ${p}`);
    }
    console.log(`${results.length - failed.length} passed, ${failed.length} failed`);
  }
  return failed.length ? 1 : 0;
}

process.exitCode = await main(process.argv.slice(2));
