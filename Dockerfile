# SuctionBoard image: the server and the worker run from the same image (different commands).
FROM python:3.11-slim-bookworm
RUN apt-get update \
 && apt-get install -y --no-install-recommends libusb-1.0-0 libgomp1 \
 && rm -rf /var/lib/apt/lists/*
# built in /build and run from / so that the installed package (with its compiled kernels), not the
# copied sources, is what gets imported
WORKDIR /build
COPY pyproject.toml README.md ./
COPY evaluator ./evaluator
COPY server ./server
COPY worker ./worker
COPY web ./web
COPY suctionboard ./suctionboard
COPY setup.py ./
# gcc only for the build of the evaluator's C kernels (evaluator/_kernels.c), removed afterwards
RUN apt-get update \
 && apt-get install -y --no-install-recommends gcc libc6-dev \
 && pip install --no-cache-dir '.[server,synth]' \
 && cd / && python -c "import evaluator._kernels" && cd /build \
 && apt-get purge -y gcc libc6-dev && apt-get autoremove -y \
 && rm -rf /var/lib/apt/lists/*
WORKDIR /
ENV SUCTIONBOARD_DATA_DIR=/data
VOLUME ["/data", "/datasets"]
EXPOSE 8000
CMD ["suctionboard", "serve", "--host", "0.0.0.0", "--port", "8000"]
