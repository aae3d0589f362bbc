# marscoax on Docker: sim, autopilot, a Zenoh router, the MCAP logger and an optional MAVProxy.
# All services share the host network namespace so the documented loopback ports hold:
#   HIL 4560+N (sim), ground 18570+N (autopilot) -> GCS 14550 / API 14540+N, Zenoh router 7447.
# Start: docker compose -f docker/compose.yaml up       (add --profile gcs for MAVProxy)
name: marscoax
x-stack: &stack
  build:
    context: ..
    dockerfile: docker/Dockerfile
  image: marscoax:latest
  network_mode: host
  restart: "no"

services:
  router:
    <<: *stack
    command: ["marscoax-router", "--listen", "tcp/127.0.0.1:7447"]
  sim:
    <<: *stack
    command: ["marscoax-sitl", "--instance", "0", "--realtime"]
  autopilot:
    <<: *stack
    depends_on: [sim, router]
    command: ["marscoax-autopilot", "--instance", "0", "--zenoh-mode", "client",
              "--zenoh-connect", "tcp/127.0.0.1:7447"]
  logger:
    <<: *stack
    depends_on: [router]
    command: ["marscoax-logger", "--instance", "0", "--out", "/logs", "--zenoh-mode", "client",
              "--zenoh-connect", "tcp/127.0.0.1:7447"]
    volumes:
      - flightlogs:/logs
  mavproxy:
    <<: *stack
    profiles: ["gcs"]
    depends_on: [autopilot]
    stdin_open: true
    tty: true
    command: ["mavproxy.py", "--master", "udpin:0.0.0.0:14550", "--console"]

volumes:
  flightlogs:
