# SVA-Twin: the virtual subsea valve actuator node (svanode) and its tools (svahub, svamaster,
# svasim) in one image. Build from the repository root:
#
#   docker build -f docker/Dockerfile -t sva-twin .
#   docker run --rm sva-twin --help
#
# The entrypoint is svanode; run the other tools with --entrypoint (see docker/README.md).
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

WORKDIR /app

# Only what the package needs (pyproject names README.md as its readme). The EDS is package
# data (src/sva/profile/data/sva.eds, installed with the package); eds/sva.eds is a relative
# symlink to it, which COPY keeps as a symlink: it resolves because src/ is copied too.
COPY pyproject.toml README.md ./
COPY src ./src
COPY eds ./eds
RUN pip install . \
    && useradd --system --no-create-home --uid 10001 sva \
    && install -d -o sva -g sva -m 0700 /var/lib/sva

# svanode's parameter files (0x1010 "save"): node-0xNN.json in SVA_STATE_DIR. The user has
# no home, so without it a save would be refused (0x08000020). A volume keeps them across
# containers; a new named volume takes the directory's owner (sva) from the image.
ENV SVA_STATE_DIR=/var/lib/sva
VOLUME ["/var/lib/sva"]

# The object dictionary of every tool in the image (sva.node.od.default_eds_path). The
# installed package finds its own copy without it; SVA_EDS keeps /app/eds/sva.eds the one
# file to replace (e.g. a bind mount) for a site-specific EDS.
ENV SVA_EDS=/app/eds/sva.eds

USER sva
# svanode exits 0 on SIGTERM (docker stop).
STOPSIGNAL SIGTERM
ENTRYPOINT ["svanode"]
CMD ["--bus", "ws://127.0.0.1:54701/", "--node-id", "0x20"]
