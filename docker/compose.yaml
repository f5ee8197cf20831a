# The gateway and a zenohd router (the official image). From the repository's root:
#
#     docker compose -f docker/compose.yaml up --build
#
# The dashboard and API on http://127.0.0.1:8080 (the host's loopback only), Zenoh tools
# connect to the router at tcp/127.0.0.1:7447. The first start prints the admin's password
# in the gateway's log (`docker compose logs gateway`).
services:
  zenohd:
    image: eclipse/zenoh:1.10.0
    command: ["--config", "/etc/zenoh/router.json5"]
    volumes:
      - ./router.json5:/etc/zenoh/router.json5:ro
    ports:
      - "127.0.0.1:7447:7447"
    restart: unless-stopped

  gateway:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    image: rig-gateway:latest
    depends_on:
      - zenohd
    environment:
      RIG_GATEWAY_ZENOH_CONNECT: tcp/zenohd:7447
      RIG_GATEWAY_RT_PRIORITY: "50"
    ports:
      - "127.0.0.1:8080:8080"
    volumes:
      - gateway-data:/var/lib/rig-gateway
    # Real-time priority and locked memory for the 500 Hz loop.
    cap_add:
      - SYS_NICE
    ulimits:
      rtprio: 99
      memlock: -1
    restart: unless-stopped

volumes:
  gateway-data: {}
