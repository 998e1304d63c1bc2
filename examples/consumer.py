#!/usr/bin/env python3
"""Consumer of borelink's Sparkplug B samples and records (docs/integration.md).

Subscribes (QoS 1, persistent session) to spBv1.0/<group>/DDATA/#, decodes each samples
message with a small protobuf reader (no generated code needed), deduplicates by
(edge node, origin, sensor, boot_epoch, seq) and rebuilds every node's sample stream per
gateway (edge node) as a pandas DataFrame, then reports gaps in seq. Record messages
(node status, pushes, calibration results) are printed once each, deduplicated by their key
(status/id; push/id + push/state; calibration/id + calibration/state).

    pip install paho-mqtt pandas
    python3 examples/consumer.py --broker 127.0.0.1 --port 1883 --group borelink --seconds 30

Several gateways on one broker are told apart by their edge node id (the topic's 4th level).
"""

import argparse
import struct
import sys
import time
from collections import defaultdict

# --- a minimal protobuf reader (wire types 0, 1, 2, 5) --------------------------------------


def _varint(buf, i):
    shift = result = 0
    while True:
        if i >= len(buf):
            raise ValueError("truncated varint")
        b = buf[i]
        i += 1
        result |= (b & 0x7F) << shift
        if not b & 0x80:
            return result, i
        shift += 7
        if shift > 63:
            raise ValueError("varint too long")


def _fields(buf):
    """Yields (field number, wire type, value) of one message."""
    i = 0
    while i < len(buf):
        key, i = _varint(buf, i)
        num, wt = key >> 3, key & 7
        if wt == 0:
            v, i = _varint(buf, i)
        elif wt == 1:
            v, i = buf[i:i + 8], i + 8
        elif wt == 2:
            n, i = _varint(buf, i)
            v, i = buf[i:i + n], i + n
        elif wt == 5:
            v, i = buf[i:i + 4], i + 4
        else:
            raise ValueError("unsupported wire type %d" % wt)
        yield num, wt, v


def _dataset_value(buf):
    for num, wt, v in _fields(buf):
        if num in (1, 2):  # int_value, long_value
            return v
        if num == 4:  # double_value
            return struct.unpack("<d", v)[0]
        if num == 3:  # float_value
            return struct.unpack("<f", v)[0]
        if num == 5:
            return bool(v)
        if num == 6:
            return v.decode()
    return None


def _dataset(buf):
    columns, rows = [], []
    for num, wt, v in _fields(buf):
        if num == 2:
            columns.append(v.decode())
        elif num == 4:
            rows.append([_dataset_value(e) for n, _, e in _fields(v) if n == 1])
    return columns, rows


def _metric(buf):
    name, value = None, None
    for num, wt, v in _fields(buf):
        if num == 1:
            name = v.decode()
        elif num in (10, 11):
            value = v
        elif num == 13:
            value = struct.unpack("<d", v)[0]
        elif num == 14:
            value = bool(v)
        elif num == 15:
            value = v.decode()
        elif num == 17:
            value = _dataset(v)
    return name, value


def decode_payload(buf):
    """Sparkplug B Payload -> (seq, {metric name: value})."""
    metrics, seq = {}, None
    for num, wt, v in _fields(buf):
        if num == 2:
            name, value = _metric(v)
            metrics[name] = value
        elif num == 3:
            seq = v
    return seq, metrics


# --- the streams ------------------------------------------------------------------------------


class Streams:
    """Samples per (edge node, origin, sensor, boot_epoch), deduplicated by seq."""

    def __init__(self):
        self.rows = defaultdict(dict)  # key -> {seq: row}
        self.duplicates = 0
        self.messages = 0

    def add(self, edge, metrics):
        key = (edge, metrics["origin"], metrics["sensor"], metrics["boot_epoch"])
        columns, rows = metrics["samples"]
        if len(rows) != metrics["count"] or (rows and rows[0][0] != metrics["first_seq"]):
            raise ValueError("message %r: count/first_seq disagree with its rows" % (key,))
        self.messages += 1
        have = self.rows[key]
        for r in rows:
            if r[0] in have:
                self.duplicates += 1
            else:
                have[r[0]] = dict(zip(columns, r), kind=metrics.get("kind"))

    def frames(self):
        import pandas as pd

        out = {}
        for key, rows in self.rows.items():
            df = pd.DataFrame.from_records(list(rows.values()))
            out[key] = df.sort_values("seq").reset_index(drop=True)
        return out

    def report(self, out=sys.stdout):
        frames = self.frames()
        print("%d messages, %d duplicate samples dropped" % (self.messages, self.duplicates), file=out)
        gaps_total = 0
        for (edge, origin, sensor, epoch), df in sorted(frames.items()):
            seq = df["seq"]
            gaps = (seq.diff().fillna(1) - 1).clip(lower=0)
            missing = int(gaps.sum())
            gaps_total += missing
            print(
                "%s node-%s sensor %s epoch %s: %d samples, seq %d..%d, %d missing in %d gaps"
                % (edge, origin, sensor, epoch, len(df), seq.iloc[0], seq.iloc[-1], missing, int((gaps > 0).sum())),
                file=out,
            )
        return gaps_total


RECORD_KEYS = {
    "status": ("status/id",),
    "push": ("push/id", "push/state"),
    "calibration": ("calibration/id", "calibration/state"),
}


def record_kind(metrics):
    """The record's folder (status, push, calibration), or None for a samples message."""
    if "samples" in metrics:
        return None
    for kind in RECORD_KEYS:
        if any(name and name.startswith(kind + "/") for name in metrics):
            return kind
    raise ValueError("neither samples nor a record")


class Records:
    """Record messages per edge node, deduplicated by their key."""

    def __init__(self):
        self.seen = set()
        self.latest_status = {}  # (edge, origin) -> metrics
        self.duplicates = 0

    def add(self, edge, metrics, out=sys.stdout):
        kind = record_kind(metrics)
        key = (edge, kind) + tuple(metrics[k] for k in RECORD_KEYS[kind])
        if key in self.seen:
            self.duplicates += 1
            return False
        self.seen.add(key)
        origin = metrics.get("origin")
        if kind == "status":
            self.latest_status[(edge, origin)] = metrics
        elif kind == "push":
            print(
                "%s node-%s push %s: %s v%s sensor %s %s%s"
                % (edge, origin, metrics["push/id"], metrics["push/triad"], metrics["push/version"],
                   metrics["push/sensor"], metrics["push/state"],
                   " (%s)" % metrics["push/reason"] if metrics.get("push/reason") else ""),
                file=out,
            )
        else:
            print(
                "%s node-%s calibration %s (%s sensor %s, plan %s): %s%s"
                % (edge, origin, metrics["calibration/id"], metrics["calibration/triad"],
                   metrics["calibration/sensor"], metrics["calibration/plan"], metrics["calibration/state"],
                   " %s" % metrics["calibration/failure_kind"] if metrics.get("calibration/failure_kind")
                   else " error %s -> %s %s" % (metrics.get("calibration/verify_error_before"),
                                              metrics.get("calibration/verify_error_after"),
                                              metrics.get("calibration/verify_unit"))),
                file=out,
            )
        return True

    def report(self, out=sys.stdout):
        for (edge, origin), m in sorted(self.latest_status.items()):
            columns, rows = m.get("status/sensors") or ([], [])
            versions = ", ".join(
                "sensor %s accel v%s gyro v%s" % (r[0], r[3], r[4]) for r in rows
            )
            print(
                "%s node-%s status: epoch %s, parent %s, hops %s, link %s, dropped %s, uptime %s s; %s"
                % (edge, origin, m["status/boot_epoch"], m.get("status/parent"), m["status/hops"],
                   m["status/link_quality"], m["status/frames_dropped"], m["status/uptime_s"], versions),
                file=out,
            )
        print("%d records, %d duplicates dropped" % (len(self.seen), self.duplicates), file=out)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--broker", default="127.0.0.1")
    ap.add_argument("--port", type=int, default=1883)
    ap.add_argument("--group", default="+", help="Sparkplug group id (default: every group)")
    ap.add_argument("--client-id", default="borelink-consumer")
    ap.add_argument("--credentials-file", help="username:password on its first line")
    ap.add_argument("--seconds", type=float, default=30.0, help="how long to listen")
    args = ap.parse_args(argv)

    import paho.mqtt.client as mqtt

    streams = Streams()
    records = Records()
    topic = "spBv1.0/%s/DDATA/#" % args.group

    def on_connect(client, userdata, flags, rc, *rest):
        client.subscribe(topic, qos=1)

    def on_message(client, userdata, msg):
        parts = msg.topic.split("/")
        if len(parts) != 5:
            return
        try:
            _, metrics = decode_payload(msg.payload)
            if record_kind(metrics) is None:
                streams.add(parts[3], metrics)
            else:
                records.add(parts[3], metrics)
        except (ValueError, KeyError) as e:
            print("bad message on %s: %s" % (msg.topic, e), file=sys.stderr)

    try:  # paho-mqtt 2
        client = mqtt.Client(mqtt.CallbackAPIVersion.VERSION1, client_id=args.client_id, clean_session=False)
    except AttributeError:  # paho-mqtt 1
        client = mqtt.Client(client_id=args.client_id, clean_session=False)
    if args.credentials_file:
        with open(args.credentials_file) as f:
            user, _, password = f.readline().rstrip("\n").partition(":")
        client.username_pw_set(user, password)
    client.on_connect = on_connect
    client.on_message = on_message
    client.connect(args.broker, args.port, keepalive=15)
    client.loop_start()
    time.sleep(args.seconds)
    client.loop_stop()
    client.disconnect()
    records.report()
    return 1 if streams.report() else 0


if __name__ == "__main__":
    sys.exit(main())
