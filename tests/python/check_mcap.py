"""Reads an ata MCAP file with the `mcap` Python package, with no ata code,
and checks what a consumer relies on.

Usage: check_mcap.py FILE [--foxglove-schemas DIR] [--expect-demos N] [--expect-images]
                       [--expect-rollouts N]

- every channel is JSON-encoded with a jsonschema schema, and every message
  validates against its channel's schema;
- with --foxglove-schemas DIR, every foxglove.X message also validates
  against Foxglove's official JSON schema DIR/X.json (from @foxglove/schemas),
  and every foxglove.CompressedImage decodes as a 128x128 PNG;
- a demonstration dataset has a manifest, steps numbered 0.. per demo, and a
  summary per demo; with --expect-demos, exactly N of them;
- a run log has one manifest and exactly one result per planned job; with
  --expect-rollouts, its /rollout/scene holds exactly N recorded rollouts
  (each entity tagged with its job, trial and outcome).
Prints a one-line summary; exits non-zero with the reason on any failure.
"""

import argparse
import base64
import json
import os
import struct
import sys
from collections import Counter, defaultdict

import jsonschema
from mcap.reader import make_reader


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("file")
    ap.add_argument("--foxglove-schemas")
    ap.add_argument("--expect-demos", type=int)
    ap.add_argument("--expect-images", action="store_true")
    ap.add_argument("--expect-rollouts", type=int)
    args = ap.parse_args()

    official = {}
    if args.foxglove_schemas:
        for name in ("SceneUpdate", "CompressedImage"):
            with open(os.path.join(args.foxglove_schemas, name + ".json")) as f:
                official["foxglove." + name] = jsonschema.Draft7Validator(json.load(f))

    validators = {}
    topics = Counter()
    steps = defaultdict(list)
    summaries = {}
    manifest = None
    planned, results = [], []
    rollouts = Counter()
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
            if schema.name in official:
                official[schema.name].validate(doc)
            if schema.name == "foxglove.CompressedImage" and official:
                png = base64.b64decode(doc["data"])
                # PNG signature, then the IHDR chunk: width and height.
                if png[:8] != b"\x89PNG\r\n\x1a\n" or struct.unpack(">II", png[16:24]) != (128, 128):
                    raise SystemExit(f"{channel.topic}: not a 128x128 PNG")
            if channel.topic == "/dataset/manifest":
                manifest = doc
            elif channel.topic == "/demo/step":
                steps[doc["demo"]].append(doc["step"])
            elif channel.topic == "/demo/summary":
                summaries[doc["demo"]] = doc
            elif channel.topic == "/job/plan":
                planned.append(doc["job"])
            elif channel.topic == "/job/result":
                results.append(doc["job"])
            elif channel.topic == "/rollout/scene":
                for entity in doc["entities"]:
                    tags = [kv["value"] for kv in entity["metadata"] if kv["key"] == "rollout"]
                    if len(tags) != 1:
                        raise SystemExit(f"/rollout/scene entity {entity['id']} has rollout tags {tags}")
                    rollouts[tags[0]] += 1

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
        if args.expect_images:
            for cam in ("/camera/agentview", "/camera/eye_in_hand"):
                if topics[cam] != topics["/demo/step"]:
                    raise SystemExit(f"{topics[cam]} images on {cam} for {topics['/demo/step']} steps")
        if args.expect_demos is not None and manifest["count"] != args.expect_demos:
            raise SystemExit(f"{manifest['count']} demos, expected {args.expect_demos}")
    if "/run/manifest" in topics:
        if topics["/run/manifest"] != 1:
            raise SystemExit(f"{topics['/run/manifest']} run manifests")
        if sorted(results) != sorted(planned) or len(set(results)) != len(results):
            raise SystemExit(f"results {sorted(results)} for planned jobs {sorted(planned)}")
    if args.expect_rollouts is not None and len(rollouts) != args.expect_rollouts:
        raise SystemExit(f"{len(rollouts)} recorded rollouts, expected {args.expect_rollouts}: {sorted(rollouts)}")
    print("ok", json.dumps(dict(sorted(topics.items()))))
    return 0


if __name__ == "__main__":
    sys.exit(main())
