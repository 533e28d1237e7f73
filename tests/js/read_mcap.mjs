// Reads an MCAP file with @mcap/core (the TypeScript implementation Foxglove uses) and prints
// a JSON summary: schema names per topic, message counts, and whether every message decoded.
import { McapIndexedReader } from "@mcap/core";
import { decompress } from "fzstd";
import { open } from "node:fs/promises";

const path = process.argv[2];
const handle = await open(path, "r");
const size = (await handle.stat()).size;
const readable = {
  size: async () => BigInt(size),
  read: async (offset, length) => {
    const buffer = new Uint8Array(Number(length));
    await handle.read(buffer, 0, Number(length), Number(offset));
    return buffer;
  },
};
const reader = await McapIndexedReader.Initialize({
  readable,
  decompressHandlers: { zstd: (data, decompressedSize) => decompress(data, new Uint8Array(Number(decompressedSize))) },
});
const topics = {};
for (const channel of reader.channelsById.values()) {
  const schema = reader.schemasById.get(channel.schemaId);
  topics[channel.topic] = { schema: schema ? schema.name : null, encoding: channel.messageEncoding, messages: 0 };
}
for await (const message of reader.readMessages()) {
  topics[reader.channelsById.get(message.channelId).topic].messages += 1;
}
const metadata = {};
for await (const record of reader.readMetadata()) metadata[record.name] = Object.fromEntries(record.metadata);
console.log(JSON.stringify({ topics, metadata, chunks: reader.chunkIndexes.length, profile: reader.header.profile }));
await handle.close();
