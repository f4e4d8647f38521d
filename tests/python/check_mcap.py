"""Reads an ata MCAP file with the `mcap` Python package, with no ata code,
and checks what a consumer relies on.

Usage: check_mcap.py FILE [--scene-schema SCENEUPDATE_JSON] [--expect-demos N]

- every channel is JSON-encoded with a jsonschema schema, and every message
  validates against its channel's schema;
- with --scene-schema, every foxglove.SceneUpdate message also validates
  against Foxglove's official JSON schema (from @foxglove/schemas);
- a demonstration dataset has a manifest, steps numbered 0.. per demo, and a
  summary per demo; with --expect-demos, exactly N of them.
Prints a one-line summary; exits non-zero with the reason on any failure.
"""

import argparse
import json
import sys
from collections import Counter, defaultdict

import jsonschema
from mcap.reader import make_reader


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("file")
    ap.add_argument("--scene-schema")
    ap.add_argument("--expect-demos", type=int)
    args = ap.parse_args()

    official = None
    if args.scene_schema:
        with open(args.scene_schema) as f:
            official = jsonschema.Draft7Validator(json.load(f))

    validators = {}
    topics = Counter()
    steps = defaultdict(list)
    summaries = {}
    manifest = None
    with open(args.file, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            if channel.message_encoding != "json" or schema.encoding != "jsonschema":
                raise SystemExit(f"{channel.topic}: encoding {channel.message_encoding}/{schema.encoding}")
            if schema.id not in validators:
                validators[schema.id] = jsonschema.Draft202012Validator(json.loads(schema.data))
            doc = json.loads(message.data)
            validators[schema.id].validate(doc)
            topics[channel.topic] += 1
            if schema.name == "foxglove.SceneUpdate" and official is not None:
                official.validate(doc)
            if channel.topic == "/dataset/manifest":
                manifest = doc
            elif channel.topic == "/demo/step":
                steps[doc["demo"]].append(doc["step"])
            elif channel.topic == "/demo/summary":
                summaries[doc["demo"]] = doc

    if "/demo/step" in topics or "/dataset/manifest" in topics:
        if manifest is None:
            raise SystemExit("no /dataset/manifest")
        if sorted(summaries) != list(range(manifest["count"])):
            raise SystemExit(f"summaries for demos {sorted(summaries)}, manifest count {manifest['count']}")
        for demo, numbers in steps.items():
            if numbers != list(range(len(numbers))):
                raise SystemExit(f"demo {demo}: steps out of order")
            if summaries[demo]["length"] != len(numbers):
                raise SystemExit(f"demo {demo}: summary length {summaries[demo]['length']}, {len(numbers)} steps")
        if args.expect_demos is not None and manifest["count"] != args.expect_demos:
            raise SystemExit(f"{manifest['count']} demos, expected {args.expect_demos}")
    print("ok", json.dumps(dict(sorted(topics.items()))))
    return 0


if __name__ == "__main__":
    sys.exit(main())
