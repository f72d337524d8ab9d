#!/usr/bin/env node
// Reads a recording with Foxglove's own MCAP reader (@mcap/core, indexed) and validates every
// foxglove.* message against the official JSON Schema of @foxglove/schemas.
//
//   node tests/js/check_mcap.mjs FILE.mcap
//
// Prints one JSON summary on stdout: topics (message count, schema, encodings), schema names,
// counts, dmpc.* messages that do not match their own registered schema (kept by design, so
// reported, not fatal) and errors. Exit 0: read and every foxglove.* message valid; 1: a check
// failed; 2: usage error or the file cannot be read as a finished MCAP.
import { open } from "node:fs/promises";
import { createRequire } from "node:module";

import { McapIndexedReader } from "@mcap/core";
import { FileHandleReadable } from "@mcap/nodejs";
import Ajv2020 from "ajv/dist/2020.js";

const require = createRequire(import.meta.url);
const foxgloveSchemas = require("@foxglove/schemas/jsonschema");
const zstd = require("@foxglove/wasm-zstd");
const MAX_ERRORS = 20;

/** JSON text with object keys sorted, to compare two schemas by value. */
function canonical(value) {
  if (Array.isArray(value)) return `[${value.map(canonical).join(",")}]`;
  if (value && typeof value === "object") {
    return `{${Object.keys(value).sort().map((k) => `${JSON.stringify(k)}:${canonical(value[k])}`).join(",")}}`;
  }
  return JSON.stringify(value);
}

/** The recorder writes zstd chunks only (mcap-python, CompressionType.ZSTD). */
async function zstdHandlers() {
  await zstd.isLoaded;
  return { zstd: (buffer, size) => new Uint8Array(zstd.decompress(buffer, Number(size))) };
}

function increment(map, key) {
  map[key] = (map[key] ?? 0) + 1;
}

async function check(path) {
  const ajv = new Ajv2020({ strict: false, allErrors: true });
  const decoder = new TextDecoder();
  const errors = [];
  const fail = (text) => {
    if (errors.length < MAX_ERRORS) errors.push(text);
    else if (errors.length === MAX_ERRORS) errors.push("... more errors left off");
  };

  const handle = await open(path, "r");
  try {
    const reader = await McapIndexedReader.Initialize({
      readable: new FileHandleReadable(handle),
      decompressHandlers: await zstdHandlers(),
    });

    // schemas: foxglove.* must be the official ones; all must compile
    const validators = new Map(); // schema id -> validate function
    const schemaNames = [];
    for (const [id, schema] of reader.schemasById) {
      schemaNames.push(schema.name);
      if (schema.encoding !== "jsonschema") {
        fail(`schema ${schema.name}: encoding ${JSON.stringify(schema.encoding)}, expected "jsonschema"`);
        continue;
      }
      const embedded = JSON.parse(decoder.decode(schema.data));
      if (schema.name.startsWith("foxglove.")) {
        const official = foxgloveSchemas[schema.name.slice("foxglove.".length)];
        if (!official) {
          fail(`schema ${schema.name}: not in @foxglove/schemas`);
          continue;
        }
        if (canonical(embedded) !== canonical(official)) {
          fail(`schema ${schema.name}: differs from the one in @foxglove/schemas`);
        }
        validators.set(id, ajv.compile(official));
      } else {
        validators.set(id, ajv.compile(embedded));
      }
    }

    const topics = {};
    for (const channel of reader.channelsById.values()) {
      const schema = reader.schemasById.get(channel.schemaId);
      topics[channel.topic] = {
        messages: 0,
        schema: schema ? schema.name : null,
        message_encoding: channel.messageEncoding,
      };
      if (channel.messageEncoding !== "json") {
        fail(`channel ${channel.topic}: message encoding ${JSON.stringify(channel.messageEncoding)}, expected "json"`);
      }
    }

    let messages = 0;
    let foxgloveValidated = 0;
    const dmpcInvalid = {};
    const notJson = {};
    for await (const msg of reader.readMessages()) {
      messages += 1;
      const channel = reader.channelsById.get(msg.channelId);
      const schema = reader.schemasById.get(channel.schemaId);
      topics[channel.topic].messages += 1;
      let data;
      try {
        data = JSON.parse(decoder.decode(msg.data));
      } catch {
        increment(notJson, channel.topic);
        if (schema?.name.startsWith("foxglove.")) fail(`${channel.topic}: a foxglove message that is not JSON`);
        continue;
      }
      const validate = validators.get(channel.schemaId);
      if (!validate) continue;
      if (schema.name.startsWith("foxglove.")) {
        foxgloveValidated += 1;
        if (!validate(data)) fail(`${channel.topic} (${schema.name}) at log time ${msg.logTime}: ${ajv.errorsText(validate.errors)}`);
      } else if (!validate(data)) {
        increment(dmpcInvalid, channel.topic);
      }
    }

    const statisticsMessages = reader.statistics ? Number(reader.statistics.messageCount) : null;
    if (statisticsMessages !== null && statisticsMessages !== messages) {
      fail(`statistics say ${statisticsMessages} messages, read ${messages}`);
    }
    return {
      file: path,
      ok: errors.length === 0,
      library: reader.header.library,
      messages,
      statistics_messages: statisticsMessages,
      foxglove_validated: foxgloveValidated,
      schemas: schemaNames.sort(),
      topics,
      dmpc_invalid: dmpcInvalid,
      not_json: notJson,
      errors,
    };
  } finally {
    await handle.close();
  }
}

async function cli() {
  const args = process.argv.slice(2);
  if (args.length !== 1) {
    console.error("usage: node check_mcap.mjs FILE.mcap");
    return 2;
  }
  let summary;
  try {
    summary = await check(args[0]);
  } catch (err) {
    console.error(`check_mcap: cannot read ${args[0]}: ${err?.message ?? err}`);
    return 2;
  }
  console.log(JSON.stringify(summary, null, 2));
  return summary.ok ? 0 : 1;
}

process.exitCode = await cli();
