#!/usr/bin/env node
// A Foxglove WebSocket client that is not hydrod's (@foxglove/ws-protocol's FoxgloveClient):
// connects to `hydrod live`, subscribes to one topic and measures what arrives.
//
//   node live-client.mjs ws://127.0.0.1:PORT /hydrod/sample SECONDS
//
// Prints "subscribed" once the topic is advertised and subscribed to, then, after SECONDS
// without a message (or on SIGTERM), one JSON line: messages received, the distinct values of
// their `cycle` field, and the latency from each message's log time (the daemon's wall clock
// when it logged the sample) to its arrival here, in ms (p50, p99, max).

import wsProtocol from "@foxglove/ws-protocol";
import WebSocket from "ws";

const { FoxgloveClient } = wsProtocol;

const [url, topic, idleArg] = process.argv.slice(2);
if (!url || !topic) {
  console.error("usage: node live-client.mjs URL TOPIC [IDLE_SECONDS]");
  process.exit(2);
}
const idleMs = Number(idleArg ?? 3) * 1000;
// The Foxglove SDK's server speaks the protocol as "foxglove.sdk.v1" (the same protocol as
// "foxglove.websocket.v1" under a new name; FoxgloveClient leaves the choice to the socket, as
// Foxglove and Lichtblick >= lichtblick-suite/lichtblick#819 do).
const client = new FoxgloveClient({
  ws: new WebSocket(url, ["foxglove.sdk.v1", FoxgloveClient.SUPPORTED_SUBPROTOCOL]),
});
const latencies = [];
const cycles = new Set();
let subscription;
let idleTimer;
const decoder = new TextDecoder();

function nowNs() {
  return BigInt(Math.round((performance.timeOrigin + performance.now()) * 1e6));
}

function finish(reason) {
  const sorted = [...latencies].sort((a, b) => a - b);
  const q = (p) => (sorted.length ? sorted[Math.min(sorted.length - 1, Math.floor(sorted.length * p))] : null);
  console.log(JSON.stringify({
    reason, messages: latencies.length, distinct_cycles: cycles.size, advertised,
    latency_ms: { p50: q(0.5), p99: q(0.99), max: sorted.length ? sorted[sorted.length - 1] : null },
  }));
  client.close();
  process.exit(0);
}

function armIdle() {
  clearTimeout(idleTimer);
  idleTimer = setTimeout(() => finish("idle"), idleMs);
}

client.on("error", (err) => {
  console.error(`live-client: ${err?.message ?? err}`);
  process.exit(1);
});
// By topic, as Foxglove and Lichtblick subscribe: a channel advertised again under a new id
// (the daemon reconnected with another schema) is subscribed to again.
let advertised = 0;
client.on("advertise", (channels) => {
  for (const channel of channels) {
    if (channel.topic !== topic) continue;
    advertised += 1;
    if (subscription !== undefined) {
      if (subscription.channelId === channel.id) continue;
      if (subscription.channelId !== undefined) client.unsubscribe(subscription.id);
    }
    subscription = { id: client.subscribe(channel.id), channelId: channel.id };
    if (advertised === 1) {
      console.log("subscribed");
      idleTimer = setTimeout(() => finish("nothing arrived"), 60000);
    }
  }
});
client.on("unadvertise", (channelIds) => {
  if (subscription !== undefined && channelIds.includes(subscription.channelId)) {
    subscription = { id: subscription.id, channelId: undefined }; // gone: nothing to unsubscribe
  }
});
client.on("message", ({ timestamp, data }) => {
  const arrived = nowNs();
  latencies.push(Number(arrived - timestamp) / 1e6);
  const value = JSON.parse(decoder.decode(data));
  cycles.add(value.cycle);
  armIdle();
});
process.on("SIGTERM", () => finish("SIGTERM"));
