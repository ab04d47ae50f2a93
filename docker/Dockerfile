# SVA-Twin: the virtual subsea valve actuator node (svanode) and its tools (svahub, svamaster,
# svasim) in one image. Build from the repository root:
#
#   docker build -f docker/Dockerfile -t sva-twin .
#   docker run --rm -it sva-twin                        # a node with its own hub (Ctrl-C stops)
#   docker run --rm sva-twin svasim run paper-1         # any tool: the command replaces the default
#
# See docker/README.md.
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

# An unprivileged user with a home (matplotlib's config and cache, python-can's ~/.canrc)
# and a writable working directory for what the tools write (svasim's reports and figures).
# /var/lib/sva: svanode's parameter files (below).
RUN useradd --create-home --home-dir /home/sva --uid 10001 --user-group \
        --shell /usr/sbin/nologin sva \
    && install -d -o sva -g sva -m 0755 /home/sva/work \
    && install -d -o sva -g sva -m 0700 /var/lib/sva

WORKDIR /app

# Reproducible builds: every runtime dependency pinned (docker/constraints.txt, generated
# from a working venv by docker/constraints.py; refresh it there). Installed first, in a
# layer of its own, so that a change of the sources does not download them again.
COPY docker/constraints.txt ./docker/constraints.txt
RUN pip install --constraint docker/constraints.txt \
        $(grep -v '^#' docker/constraints.txt)

# Only what the package needs (pyproject names README.md as its readme). The EDS is package
# data (src/sva/profile/data/sva.eds, installed with the package); eds/sva.eds is a relative
# symlink to it, which COPY keeps as a symlink: it resolves because src/ is copied too.
COPY pyproject.toml README.md ./
COPY src ./src
COPY eds ./eds
RUN pip install --constraint docker/constraints.txt '.[plot]'
COPY docker/sva-node-with-hub /usr/local/bin/sva-node-with-hub

# svanode's parameter files (0x1010 "save"): node-0xNN.json in SVA_STATE_DIR. A volume
# keeps them across containers; a new named volume takes the directory's owner (sva) from
# the image.
ENV SVA_STATE_DIR=/var/lib/sva
VOLUME ["/var/lib/sva"]

# The object dictionary of every tool in the image (sva.node.od.default_eds_path). The
# installed package finds its own copy without it; SVA_EDS keeps /app/eds/sva.eds the one
# file to replace (e.g. a bind mount) for a site-specific EDS.
ENV SVA_EDS=/app/eds/sva.eds
# The bus of svamaster (and of a second svanode) run in the container: the default
# command's in-container hub. --bus on the command line wins (--bus vcan0, ...).
ENV SVA_BUS=ws://127.0.0.1:54701/

USER sva
WORKDIR /home/sva/work
# svanode and svahub exit 0 on SIGTERM (docker stop); so does sva-node-with-hub.
STOPSIGNAL SIGTERM
CMD ["sva-node-with-hub", "--node-id", "0x20", "--test-mode"]
