# A BlueOS extension image of SANS: `sans run` with its web page on port 8750, on the
# architectures BlueOS runs on (Raspberry Pi 3/4 on 32-bit BlueOS: linux/arm/v7; Pi 4/5 and
# other 64-bit boards: linux/arm64; x86 companions: linux/amd64). Build from the repository's
# root, for all three at once:
#   docker buildx build --platform linux/arm/v7,linux/arm64,linux/amd64 -f blueos/Dockerfile \
#     --build-arg REPO_URL=https://github.com/OWNER/sans -t OWNER/blueos-sans:0.1.0 .
# BlueOS reads the labels below (the extensions repository's consolidate step: authors, links,
# tags, company and permissions are JSON5; readme is fetched as text/plain with {tag} replaced
# by the image's tag). tests/mavlink/test_blueos.py parses them the same way.
FROM rust:1.85-bookworm AS build
WORKDIR /src
COPY . .
RUN cargo build --release --locked --bin sans

FROM debian:bookworm-slim
COPY --from=build /src/target/release/sans /usr/bin/sans
COPY configs/ /etc/sans/examples/
# The parameter file and the signing timestamps live in /data, a volume BlueOS keeps
# (/usr/blueos/extensions/sans on the host, from the permissions' Binds).
VOLUME /data
EXPOSE 8750/tcp
# 0.0.0.0: BlueOS's helper only lists servers it can reach from outside (0.0.0.0 or ::).
# udpin:0.0.0.0:14660: BlueOS's MAVLink router is given this as a UDP client endpoint in its
# Vehicle setup page; the unit joins the autopilot as a peripheral (component 200).
ENTRYPOINT ["/usr/bin/sans", "run", "--config", "/etc/sans/examples/companion.toml", "--http", "0.0.0.0:8750", "--param-file", "/data/params.toml"]
CMD ["--peripheral", "--link", "udpin:0.0.0.0:14660"]

ARG REPO_URL=https://github.com/OWNER/sans
LABEL version="0.1.0"
LABEL type="device-integration"
LABEL tags='["navigation", "positioning", "ins", "dead-reckoning", "kalman-filter"]'
LABEL authors='[{"name": "SANS developers", "email": "sans@example.org"}]'
LABEL company='{"name": "SANS", "about": "Small AUV Navigation System (after Yun et al., IEEE JOE 1999)", "email": "sans@example.org"}'
LABEL readme="${REPO_URL}/raw/{tag}/README.md"
LABEL links="{\"website\": \"${REPO_URL}\", \"support\": \"${REPO_URL}/issues\"}"
LABEL requirements="core >= 1.1"
LABEL permissions='{\
  "ExposedPorts": {"8750/tcp": {}, "14660/udp": {}},\
  "HostConfig": {\
    "Binds": ["/usr/blueos/extensions/sans:/data"],\
    "PortBindings": {"8750/tcp": [{"HostPort": ""}], "14660/udp": [{"HostPort": "14660"}]},\
    "NetworkMode": "host"\
  }\
}'
