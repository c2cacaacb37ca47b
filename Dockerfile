# SuctionBoard image: the server and the worker run from the same image (different commands).
FROM python:3.11-slim-bookworm
RUN apt-get update \
 && apt-get install -y --no-install-recommends libusb-1.0-0 libgomp1 \
 && rm -rf /var/lib/apt/lists/*
WORKDIR /app
COPY pyproject.toml README.md ./
COPY evaluator ./evaluator
COPY server ./server
COPY worker ./worker
COPY web ./web
COPY suctionboard ./suctionboard
RUN pip install --no-cache-dir '.[server,synth]'
ENV SUCTIONBOARD_DATA_DIR=/data
VOLUME ["/data", "/datasets"]
EXPOSE 8000
CMD ["suctionboard", "serve", "--host", "0.0.0.0", "--port", "8000"]
