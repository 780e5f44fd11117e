"""Schemathesis hooks for .ci/schemathesis.sh: a tar upload's body is bytes, sent as the
built-in binary serializer sends application/octet-stream (schemathesis has no serializer
of its own for application/x-tar, the one content type of POST …/archive)."""

import schemathesis

schemathesis.serializer.alias("application/x-tar", "application/octet-stream")
