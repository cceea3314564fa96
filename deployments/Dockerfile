# The bite agent image: non-root, with a health check; its entrypoint is bite-agent. It holds the whole
# package with its dependencies (numpy, matplotlib, Pillow for the camera and plots), about 570 MB.
# Build from the repository root:  docker build -f deployments/Dockerfile -t bite:latest .
# The build stage installs bite into a virtual environment that the final stage copies whole, so
# no wheel, build tool or pip cache reaches the final image (a file deleted by a later layer would
# still be in the image).
FROM python:3.11-slim AS build
RUN python -m venv /opt/bite
WORKDIR /src
COPY pyproject.toml setup.py README.md ./
COPY bite ./bite
COPY cli ./cli
COPY examples ./examples
RUN /opt/bite/bin/pip install --no-cache-dir --disable-pip-version-check . \
 && /opt/bite/bin/pip uninstall --yes pip setuptools

FROM python:3.11-slim
RUN useradd --create-home --uid 10001 bite
COPY --from=build /opt/bite /opt/bite
ENV PATH=/opt/bite/bin:$PATH
COPY examples /app/examples
WORKDIR /app
USER bite
# healthy while the agent touches its health file (once a second); the simulator overrides this
HEALTHCHECK --interval=5s --timeout=3s --start-period=30s --retries=3 \
  CMD python -c "import os, sys, time; sys.exit(time.time() - os.path.getmtime('/tmp/bite-health') > 5)"
ENTRYPOINT ["bite-agent"]
