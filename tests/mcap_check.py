"""Opens a benthic MCAP recording with the PyPI `mcap` reader and prints, as JSON, its
channels (topic, schema name and encodings, message count), its metadata records and its
message time range. Used by tests/it/record_python.rs."""
import json
import sys

from mcap.reader import make_reader


def main(path):
    channels = {}
    first, last = None, None
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages():
            c = channels.setdefault(
                channel.topic,
                {
                    "schema": schema.name if schema else None,
                    "schema_encoding": schema.encoding if schema else None,
                    "message_encoding": channel.message_encoding,
                    "count": 0,
                },
            )
            json.loads(message.data)
            c["count"] += 1
            t = message.log_time
            first = t if first is None else min(first, t)
            last = t if last is None else max(last, t)
        metadata = [
            {"name": m.name, "keys": sorted(m.metadata)} for m in reader.iter_metadata()
        ]
        summary = reader.get_summary()
    print(
        json.dumps(
            {
                "channels": channels,
                "metadata": metadata,
                "first_ns": first,
                "last_ns": last,
                "has_summary": summary is not None,
            }
        )
    )


if __name__ == "__main__":
    main(sys.argv[1])
