# A laptop team: a zenoh router, the simulated AIBO world, one agent container per robot.
# Regenerate after changing the spec's robots:
#   bite deploy compose examples/formation/formation.yaml > deployments/compose/docker-compose.yml
name: bite-formation
services:
  zenohd:
    image: eclipse/zenoh:1.10.2
    restart: unless-stopped
    command:
    - --no-multicast-scouting
    - -l
    - tcp/0.0.0.0:7447
    environment:
    - RUST_LOG=info
  aibo-sim:
    build:
      context: ../..
      dockerfile: deployments/Dockerfile
    image: bite:latest
    entrypoint:
    - bite
    command:
    - aibo-sim
    - --spec
    - /app/examples/formation/formation.yaml
    - --bind
    - 0.0.0.0
    - --port-stride
    - '100'
    - --speed
    - '1.0'
    healthcheck:
      test:
      - CMD
      - python
      - -c
      - import socket; socket.create_connection(('127.0.0.1', 10020), 2)
      interval: 5s
      timeout: 3s
      retries: 5
  agent-a:
    build:
      context: ../..
      dockerfile: deployments/Dockerfile
    image: bite:latest
    command:
    - --spec
    - /app/examples/formation/formation.yaml
    - --robot
    - a
    - --connect
    - tcp/zenohd:7447
    - --driver
    - aibo
    - --aibo-host
    - aibo-sim
    - --port-offset
    - '0'
    - --speed
    - '1.0'
    - --health-file
    - /tmp/bite-health
    depends_on:
      zenohd:
        condition: service_started
      aibo-sim:
        condition: service_healthy
  agent-b:
    build:
      context: ../..
      dockerfile: deployments/Dockerfile
    image: bite:latest
    command:
    - --spec
    - /app/examples/formation/formation.yaml
    - --robot
    - b
    - --connect
    - tcp/zenohd:7447
    - --driver
    - aibo
    - --aibo-host
    - aibo-sim
    - --port-offset
    - '100'
    - --speed
    - '1.0'
    - --health-file
    - /tmp/bite-health
    depends_on:
      zenohd:
        condition: service_started
      aibo-sim:
        condition: service_healthy
  agent-c:
    build:
      context: ../..
      dockerfile: deployments/Dockerfile
    image: bite:latest
    command:
    - --spec
    - /app/examples/formation/formation.yaml
    - --robot
    - c
    - --connect
    - tcp/zenohd:7447
    - --driver
    - aibo
    - --aibo-host
    - aibo-sim
    - --port-offset
    - '200'
    - --speed
    - '1.0'
    - --health-file
    - /tmp/bite-health
    depends_on:
      zenohd:
        condition: service_started
      aibo-sim:
        condition: service_healthy
