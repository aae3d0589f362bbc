# marscoax flight stack: one image, every console script (sim, autopilot, logger, router, GCS tools).
FROM python:3.11-slim
WORKDIR /opt/marscoax
COPY pyproject.toml README.md ./
COPY marscoax_base marscoax_base
COPY sitl sitl
COPY autopilot autopilot
COPY gcs_tools gcs_tools
RUN pip install --no-cache-dir . && pip install --no-cache-dir --no-deps MAVProxy \
    && pip install --no-cache-dir pyserial pynmeagps defusedxml
ENV PYTHONUNBUFFERED=1
CMD ["marscoax", "--help"]
