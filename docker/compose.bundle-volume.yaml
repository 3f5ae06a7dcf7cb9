# Override: serve a bundle built outside the image, from a read-only bind mount.
#
#   target/release/facesynth build --out models/default.facesynth      # or any bundle
#   docker compose -f docker/compose.yaml -f docker/compose.bundle-volume.yaml up -d
#
# FACESYNTH_BUNDLE_DIR (default: the repo's models/, relative to docker/) is mounted at
# /bundle read-only; FACESYNTH_BUNDLE_FILE names the file in it. The replicas map the same
# host file, so they share its page-cache pages. The file must be readable by uid 10001
# (mode 0444 is enough) and must exist: in the container the service cannot build one.
# Replace a bundle by writing a new file and renaming it over the old one (what
# `facesynth build` does), then restart the replicas; never rewrite a mapped file in place.

services:
  facesynth:
    environment:
      - FACESYNTH_BUNDLE=/bundle/${FACESYNTH_BUNDLE_FILE:-default.facesynth}
    volumes:
      - type: bind
        source: ${FACESYNTH_BUNDLE_DIR:-../models}
        target: /bundle
        read_only: true
