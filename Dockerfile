# One image for the app replicas and the job workers (docker-compose.yml runs both).
FROM python:3.11-slim
WORKDIR /app
COPY pyproject.toml constraints.txt README.md ./
COPY service ./service
COPY migrations ./migrations
COPY alembic.ini ./
COPY templates ./templates
COPY static ./static
# Editable, as the README installs it: migrations/, templates/ and static/ are found beside the package.
RUN pip install --no-cache-dir -c constraints.txt -e .
ENV DEMEANOR_DATA_DIR=/data
VOLUME /data
EXPOSE 8000
CMD ["demeanor", "serve", "--host", "0.0.0.0", "--port", "8000"]
