// motionwords client for Node.js: wire encoding (SPEC 2-7) and the ZeroMQ channels (SPEC 1, 3).
export {
  codePoints, decode, DEFAULT_LIMITS, encode, isPrintable, PROTOCOL_VERSION, ProtocolError, STATUS_TOPIC, TOPICS,
} from "./wire.js";
export { control, ControlError, ENDPOINTS, Sender, Subscriber } from "./client.js";
