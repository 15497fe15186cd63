// Decode an MCAP file with Foxglove's TypeScript stack and print every message as JSON on stdout:
// @mcap/core reads the file through its summary and indexes (McapIndexedReader), @mcap/support
// decompresses the chunks, @foxglove/rosmsg parses the ros2msg schemas and @foxglove/rosmsg2-serialization
// decodes the CDR. test/test_bag_foxglove.py compares the output with mpr_ros's own reader.
//     node test/ts/read_bag.mjs BAG_0.mcap > out.json
import { open } from "node:fs/promises";
import { McapIndexedReader } from "@mcap/core";
import { loadDecompressHandlers } from "@mcap/support";
import { parse } from "@foxglove/rosmsg";
import { MessageReader } from "@foxglove/rosmsg2-serialization";

const path = process.argv[2];
const handle = await open(path, "r");
const size = BigInt((await handle.stat()).size);
const readable = {
  size: async () => size,
  read: async (offset, length) => {
    const buffer = new Uint8Array(Number(length));
    await handle.read(buffer, 0, Number(length), Number(offset));
    return buffer;
  },
};
const reader = await McapIndexedReader.Initialize({
  readable,
  decompressHandlers: await loadDecompressHandlers(),
});

const decoders = new Map();
const topics = {};
for (const [id, channel] of reader.channelsById) {
  const schema = reader.schemasById.get(channel.schemaId);
  if (schema.encoding !== "ros2msg" || channel.messageEncoding !== "cdr") {
    throw new Error(`${channel.topic}: schema ${schema.encoding} / messages ${channel.messageEncoding}, ` +
      "expected ros2msg / cdr");
  }
  const definitions = parse(new TextDecoder().decode(schema.data), { ros2: true });
  decoders.set(id, new MessageReader(definitions));
  topics[channel.topic] = {
    type: schema.name,
    count: Number(reader.statistics.channelMessageCounts.get(id) ?? 0n),
    metadata: Object.fromEntries(channel.metadata),
  };
}

const plain = (_key, value) => {
  if (typeof value === "bigint") return Number(value);
  if (ArrayBuffer.isView(value)) return Array.from(value);
  return value;
};
const messages = [];
for await (const m of reader.readMessages()) {
  messages.push({
    topic: reader.channelsById.get(m.channelId).topic,
    log_time: m.logTime.toString(),
    publish_time: m.publishTime.toString(),
    message: decoders.get(m.channelId).readMessage(m.data),
  });
}
await handle.close();
process.stdout.write(JSON.stringify({ profile: reader.header.profile, topics, messages }, plain));
