# The bite agent image: small, non-root, with a health check; its entrypoint is bite-agent.
# Build from the repository root:  docker build -f deployments/Dockerfile -t bite:latest .
FROM python:3.11-slim AS build
WORKDIR /src
COPY pyproject.toml README.md ./
COPY bite ./bite
COPY cli ./cli
RUN pip wheel --no-cache-dir --wheel-dir /wheels .

FROM python:3.11-slim
RUN useradd --create-home --uid 10001 bite
COPY --from=build /wheels /wheels
RUN pip install --no-cache-dir /wheels/*.whl && rm -rf /wheels
COPY examples /app/examples
WORKDIR /app
USER bite
# healthy while the agent touches its health file (once a second); the simulator overrides this
HEALTHCHECK --interval=5s --timeout=3s --start-period=30s --retries=3 \
  CMD python -c "import os, sys, time; sys.exit(time.time() - os.path.getmtime('/tmp/bite-health') > 5)"
ENTRYPOINT ["bite-agent"]
