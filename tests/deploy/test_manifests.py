"""Static checks of ``deploy/``: the Kubernetes manifests, the compose file and their README.

No cluster and no Docker engine: the kustomizations are rendered by a small strategic-merge
renderer below (only the kustomize fields the manifests use; any other field fails the test
rather than being ignored; where ``kubectl`` is installed its ``kubectl kustomize`` output must
equal the renderer's), and every rendered variant (base, dev, prod) is checked against the
code it deploys:

- probes hit routes that the real FastAPI app (``create_app`` with a test registry) answers
  with 200, on the container port that the ConfigMap's ``FFHFLOW_HTTP_PORT`` names;
- every ``FFHFLOW_*`` key is a ``ServiceSettings`` field, and the ConfigMap validates as
  settings;
- container command lines parse with the real ``ffhflow`` CLI parser;
- terminationGracePeriodSeconds exceeds preStop sleep + drain timeout; threads fit the CPUs;
- Services, the HPA, the PDB and anti-affinity select the pods they are meant for;
- compose builds Dockerfile targets that exist and probes a real route.
"""

from __future__ import annotations

import copy
import json
import math
import os
import re
import shutil
import subprocess
import tomllib
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import pytest
import yaml

from service.cli import SUBCOMMANDS, make_parser
from service.config import ServiceSettings
from service.protocol.rest.app import create_app
from tests.protocol.doubles import DeterministicPipeline, StaticRegistry

ROOT = Path(__file__).resolve().parents[2]
DEPLOY = ROOT / "deploy"
K8S = DEPLOY / "k8s"
COMPOSE = DEPLOY / "compose.yaml"
DOCKERFILE = ROOT / "Dockerfile"
VARIANTS = {
    "base": K8S / "base",
    "dev": K8S / "overlays" / "dev",
    "prod": K8S / "overlays" / "prod",
}

SERVER = "ffhflow-server"
SIM_WORKER = "ffhflow-sim-worker"
PREFIX = "FFHFLOW_"
OUR_IMAGES = {"ffhflow-service": "runtime", "ffhflow-service-sim": "sim"}
"""Image name -> the Dockerfile target it is built from."""

Doc = dict[str, Any]


# --- loading ---------------------------------------------------------------------------------


def load_docs(path: Path) -> list[Doc]:
    """Every non-empty document of a (multi-document) YAML file."""
    with path.open(encoding="utf-8") as stream:
        docs = [doc for doc in yaml.safe_load_all(stream) if doc is not None]
    for doc in docs:
        assert isinstance(doc, dict), f"{path}: a document is not a mapping"
    return docs


def yaml_files() -> list[Path]:
    return sorted([*DEPLOY.rglob("*.yaml"), *DEPLOY.rglob("*.yml")])


def dockerfile_text() -> str:
    return DOCKERFILE.read_text(encoding="utf-8")


def dockerfile_stages() -> dict[str, str]:
    """Stage name -> its text (from its ``FROM`` line to the next one)."""
    text = dockerfile_text()
    matches = list(re.finditer(r"^FROM\s+\S+\s+AS\s+(\S+)\s*$", text, re.MULTILINE | re.I))
    return {
        m.group(1): text[m.start() : matches[i + 1].start() if i + 1 < len(matches) else None]
        for i, m in enumerate(matches)
    }


def dockerfile_entrypoint() -> list[str]:
    """The exec-form ENTRYPOINT of the images (``sim`` inherits ``runtime``'s)."""
    found = re.findall(r"^ENTRYPOINT\s+(\[.*\])\s*$", dockerfile_stages()["runtime"], re.M)
    assert found, "the runtime stage has no exec-form ENTRYPOINT"
    return list(json.loads(found[-1]))


def image_uid() -> int:
    found = re.search(r"useradd\b.*--uid\s+(\d+)", dockerfile_stages()["runtime"])
    assert found, "the runtime stage creates no user with a fixed --uid"
    return int(found.group(1))


# --- a minimal kustomize ---------------------------------------------------------------------

KUSTOMIZATION_KEYS = {"apiVersion", "kind", "resources", "patches", "namespace", "images"}
CLUSTER_SCOPED = {"Namespace", "ClusterRole", "ClusterRoleBinding", "PersistentVolume"}
WORKLOADS = {"Deployment", "StatefulSet", "DaemonSet", "Job"}


def strategic_merge(base: Any, patch: Any) -> Any:
    """Strategic-merge ``patch`` into ``base``: maps merge, lists of named maps merge by name,
    other lists are replaced, ``null`` deletes a key."""
    if isinstance(base, dict) and isinstance(patch, dict):
        merged = dict(base)
        for key, value in patch.items():
            if value is None:
                merged.pop(key, None)
            elif key in merged:
                merged[key] = strategic_merge(merged[key], value)
            else:
                merged[key] = copy.deepcopy(value)
        return merged
    named = isinstance(base, list) and isinstance(patch, list)
    named = named and all(isinstance(x, dict) and "name" in x for x in [*base, *patch])
    if named:
        merged_list = list(base)
        index = {item["name"]: i for i, item in enumerate(merged_list)}
        for item in patch:
            if item["name"] in index:
                i = index[item["name"]]
                merged_list[i] = strategic_merge(merged_list[i], item)
            else:
                merged_list.append(copy.deepcopy(item))
        return merged_list
    return copy.deepcopy(patch)


def pod_spec(doc: Doc) -> Doc:
    return doc["spec"]["template"]["spec"]


def split_image(image: str) -> tuple[str, str | None]:
    name, sep, tag = image.rpartition(":")
    if not sep or "/" in tag:
        return image, None
    return name, tag


def render(folder: Path) -> list[Doc]:
    """The resources a kustomization folder produces."""
    kustomization = load_docs(folder / "kustomization.yaml")
    assert len(kustomization) == 1, f"{folder}: kustomization.yaml must be one document"
    spec = kustomization[0]
    assert spec.get("kind") == "Kustomization", folder
    unknown = set(spec) - KUSTOMIZATION_KEYS
    assert not unknown, f"{folder}: fields the test's renderer does not model: {unknown}"
    docs: list[Doc] = []
    for entry in spec.get("resources", []):
        target = (folder / entry).resolve()
        assert target.exists(), f"{folder}/kustomization.yaml: resource {entry} does not exist"
        docs += render(target) if target.is_dir() else copy.deepcopy(load_docs(target))
    for entry in spec.get("patches", []):
        assert set(entry) == {"path"}, f"{folder}: only file patches are modelled: {entry}"
        path = folder / entry["path"]
        assert path.is_file(), f"{folder}/kustomization.yaml: patch {entry['path']} is missing"
        for patch in load_docs(path):
            key = (patch["kind"], patch["metadata"]["name"])
            hits = [i for i, d in enumerate(docs) if (d["kind"], d["metadata"]["name"]) == key]
            assert len(hits) == 1, f"{path}: patch target {key} matches {len(hits)} resources"
            docs[hits[0]] = strategic_merge(docs[hits[0]], patch)
    for image in spec.get("images", []):
        used = False
        for doc in docs:
            if doc["kind"] not in WORKLOADS:
                continue
            for container in pod_spec(doc)["containers"]:
                name, tag = split_image(container["image"])
                if name == image["name"]:
                    used = True
                    container["image"] = f"{image.get('newName', name)}:{image.get('newTag', tag)}"
        assert used, f"{folder}: images entry {image['name']} matches no container"
    if "namespace" in spec:
        for doc in docs:
            if doc["kind"] not in CLUSTER_SCOPED:
                doc["metadata"]["namespace"] = spec["namespace"]
    return docs


# --- fixtures --------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def route_status() -> Iterator[dict[str, int]]:
    """GET status of every parameter-free route of the real REST app, models loaded."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        from fastapi.testclient import TestClient
    app = create_app(ServiceSettings(grpc_port=None), StaticRegistry([DeterministicPipeline()]))
    paths = [
        path for path, ops in app.openapi()["paths"].items() if "get" in ops and "{" not in path
    ]
    with TestClient(app) as client:
        yield {path: client.get(path).status_code for path in paths}


@pytest.fixture(scope="module", params=sorted(VARIANTS))
def variant(request: pytest.FixtureRequest) -> tuple[str, list[Doc]]:
    return request.param, render(VARIANTS[request.param])


def find(docs: list[Doc], kind: str, name: str) -> Doc:
    hits = [d for d in docs if d["kind"] == kind and d["metadata"]["name"] == name]
    assert len(hits) == 1, f"{len(hits)} {kind}/{name}"
    return hits[0]


def server_container(docs: list[Doc]) -> Doc:
    containers = pod_spec(find(docs, "Deployment", SERVER))["containers"]
    return next(c for c in containers if c["name"] == "server")


def config(docs: list[Doc]) -> dict[str, str]:
    return find(docs, "ConfigMap", SERVER)["data"]


def settings_from(env: dict[str, str], monkeypatch: pytest.MonkeyPatch) -> ServiceSettings:
    """``ServiceSettings`` read from exactly ``env`` (as the container would)."""
    for key in list(os.environ):
        if key.startswith(PREFIX):
            monkeypatch.delenv(key)
    for key, value in env.items():
        monkeypatch.setenv(key, value)
    return ServiceSettings()


def cpu_cores(quantity: str | int | float) -> float:
    text = str(quantity)
    return int(text[:-1]) / 1000 if text.endswith("m") else float(text)


def port_number(container: Doc, port: str | int) -> int:
    if isinstance(port, int):
        return port
    named = [p["containerPort"] for p in container.get("ports", []) if p.get("name") == port]
    assert named, f"container {container['name']} has no port named {port}"
    return int(named[0])


def argv(container: Doc) -> list[str]:
    """The process command line: command (else the image ENTRYPOINT) + args."""
    return [*container.get("command", dockerfile_entrypoint()), *container.get("args", [])]


def parse_ffhflow(line: list[str]) -> Any:
    assert line[0] == "ffhflow", f"not an ffhflow command: {line}"
    assert line[1] in SUBCOMMANDS, f"unknown subcommand {line[1]!r} (have {sorted(SUBCOMMANDS)})"
    try:
        return make_parser().parse_args(line[1:])
    except SystemExit as error:  # argparse exits on bad arguments
        raise AssertionError(f"ffhflow rejects {line}") from error


def prestop_sleep_s(container: Doc) -> float:
    hook = container.get("lifecycle", {}).get("preStop", {})
    if "sleep" in hook:
        return float(hook["sleep"]["seconds"])
    command = hook.get("exec", {}).get("command", [])
    return float(command[1]) if command[:1] == ["sleep"] else 0.0


def selects(selector: dict[str, str], labels: dict[str, str]) -> bool:
    return bool(selector) and all(labels.get(k) == v for k, v in selector.items())


# --- every file ------------------------------------------------------------------------------


@pytest.mark.parametrize("path", yaml_files(), ids=lambda p: str(p.relative_to(DEPLOY)))
def test_yaml_parses(path: Path) -> None:
    docs = load_docs(path)
    assert docs, f"{path} is empty"
    if path == COMPOSE or path.name == "kustomization.yaml":
        return
    for doc in docs:
        assert {"apiVersion", "kind", "metadata"} <= set(doc), f"{path}: not a k8s object"
        assert doc["metadata"].get("name"), f"{path}: {doc['kind']} without a name"


@pytest.mark.skipif(shutil.which("kubectl") is None, reason="kubectl is not installed")
@pytest.mark.parametrize("name", sorted(VARIANTS))
def test_renderer_matches_kubectl_kustomize(name: str) -> None:
    """The renderer above gives what ``kubectl kustomize`` gives (no cluster needed)."""
    built = subprocess.run(
        ["kubectl", "kustomize", str(VARIANTS[name])],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert built.returncode == 0, built.stderr
    real = [d for d in yaml.safe_load_all(built.stdout) if d is not None]

    def by_key(docs: list[Doc]) -> dict[tuple[str, str], Doc]:
        return {(d["kind"], d["metadata"]["name"]): d for d in docs}

    assert by_key(real) == by_key(render(VARIANTS[name]))


def test_every_manifest_is_used() -> None:
    """Each YAML under k8s/ is a kustomization, or listed as a resource or a patch."""
    referenced: set[Path] = set()
    for kustomization in K8S.rglob("kustomization.yaml"):
        spec = load_docs(kustomization)[0]
        entries = [*spec.get("resources", []), *(p["path"] for p in spec.get("patches", []))]
        referenced |= {(kustomization.parent / e).resolve() for e in entries}
    for path in K8S.rglob("*.yaml"):
        if path.name != "kustomization.yaml":
            assert path.resolve() in referenced, f"{path} is in no kustomization"


# --- rendered variants -----------------------------------------------------------------------


def test_unique_objects(variant: tuple[str, list[Doc]]) -> None:
    _, docs = variant
    keys = [(d["kind"], d["metadata"]["name"]) for d in docs]
    assert len(keys) == len(set(keys)), keys


def test_configmap_keys_are_settings(
    variant: tuple[str, list[Doc]], monkeypatch: pytest.MonkeyPatch
) -> None:
    _, docs = variant
    data = config(docs)
    fields = set(ServiceSettings.model_fields)
    for key, value in data.items():
        assert key.startswith(PREFIX), key
        assert key[len(PREFIX) :].lower() in fields, f"{key} is no ServiceSettings field"
        assert isinstance(value, str), f"{key}: ConfigMap values must be strings"
    assert PREFIX + "API_KEYS" not in data, "API keys belong in a Secret"
    settings_from(data, monkeypatch)  # the server would start with these


def test_probes_hit_real_routes_on_the_http_port(
    variant: tuple[str, list[Doc]], route_status: dict[str, int]
) -> None:
    _, docs = variant
    container = server_container(docs)
    http_port = int(config(docs)[PREFIX + "HTTP_PORT"])
    assert port_number(container, "http") == http_port
    expected = {
        "livenessProbe": "/v2/health/live",
        "readinessProbe": "/v2/health/ready",
        "startupProbe": "/v2/health/ready",
    }
    for probe_name, path in expected.items():
        probe = container[probe_name]["httpGet"]
        assert probe["path"] == path, f"{probe_name} must probe {path}"
        assert route_status.get(probe["path"]) == 200, f"{probe_name}: {probe['path']} not served"
        assert port_number(container, probe["port"]) == http_port, probe_name
    startup = container["startupProbe"]
    budget = startup["failureThreshold"] * startup.get("periodSeconds", 10)
    assert budget >= 120, f"startupProbe allows only {budget} s for model load + warm-up"
    assert "initialDelaySeconds" not in container["livenessProbe"], "startupProbe gates it"


def test_grpc_port(variant: tuple[str, list[Doc]]) -> None:
    _, docs = variant
    grpc_port = int(config(docs)[PREFIX + "GRPC_PORT"])
    assert port_number(server_container(docs), "grpc") == grpc_port


def test_grace_period_covers_prestop_and_drain(variant: tuple[str, list[Doc]]) -> None:
    _, docs = variant
    container = server_container(docs)
    default = ServiceSettings.model_fields["drain_timeout_s"].default
    drain = float(config(docs).get(PREFIX + "DRAIN_TIMEOUT_S", default))
    grace = pod_spec(find(docs, "Deployment", SERVER))["terminationGracePeriodSeconds"]
    sleep = prestop_sleep_s(container)
    assert 0 < sleep <= 10, "preStop should sleep a few seconds so endpoints drop first"
    assert grace > sleep + drain, f"grace {grace} s <= preStop {sleep} s + drain {drain} s"
    assert grace > default


def test_threads_fit_cpus(variant: tuple[str, list[Doc]], monkeypatch: pytest.MonkeyPatch) -> None:
    """Serving conventions section 6: worker threads x intra-op threads <= cores."""
    _, docs = variant
    settings = settings_from(config(docs), monkeypatch)
    cores = cpu_cores(server_container(docs)["resources"]["limits"]["cpu"])
    assert settings.intra_op_threads >= 1, "pin intra-op threads, 0 means all cores"
    assert settings.worker_threads * settings.intra_op_threads <= math.ceil(cores)


def test_server_commands_parse(variant: tuple[str, list[Doc]]) -> None:
    _, docs = variant
    assert parse_ffhflow(argv(server_container(docs))).command == "serve"


def test_sim_worker(variant: tuple[str, list[Doc]]) -> None:
    _, docs = variant
    worker = find(docs, "Deployment", SIM_WORKER)
    container = pod_spec(worker)["containers"][0]
    args = parse_ffhflow(argv(container))
    assert args.command == "sim-worker"
    data = config(docs)
    assert args.queue == data[PREFIX + "SIM_QUEUE_URL"], "server and workers share one queue"
    assert args.queue_name == data.get(PREFIX + "SIM_QUEUE_NAME", args.queue_name)
    assert args.workers <= cpu_cores(container["resources"]["limits"]["cpu"])
    assert pod_spec(worker)["terminationGracePeriodSeconds"] > args.drain
    assert split_image(container["image"])[0].endswith("ffhflow-service-sim")
    # the queue's host:port is the Redis Service, which selects the Redis pods
    url = urlsplit(args.queue)
    service = find(docs, "Service", url.hostname or "")
    assert url.port in [p["port"] for p in service["spec"]["ports"]]
    redis = find(docs, "StatefulSet", url.hostname or "")
    assert selects(service["spec"]["selector"], redis["spec"]["template"]["metadata"]["labels"])


def test_redis_is_durable(variant: tuple[str, list[Doc]]) -> None:
    _, docs = variant
    redis = find(docs, "StatefulSet", "redis")
    container = pod_spec(redis)["containers"][0]
    line = [*container.get("command", []), *container.get("args", [])]
    options = dict(zip(line[1::2], line[2::2], strict=False))
    assert line[0] == "redis-server"
    assert options.get("--appendonly") == "yes", "docs/sim-queue.md: appendonly yes"
    assert options.get("--maxmemory-policy") == "noeviction", "never evict queued jobs"
    claims = {t["metadata"]["name"] for t in redis["spec"]["volumeClaimTemplates"]}
    mounts = {m["name"]: m["mountPath"] for m in container["volumeMounts"]}
    assert any(mounts.get(name) == options.get("--dir") for name in claims), "AOF not on a PVC"


def test_services_select_their_pods(variant: tuple[str, list[Doc]]) -> None:
    _, docs = variant
    server = find(docs, "Deployment", SERVER)
    pod_labels = server["spec"]["template"]["metadata"]["labels"]
    assert selects(server["spec"]["selector"]["matchLabels"], pod_labels)
    service = find(docs, "Service", SERVER)
    assert selects(service["spec"]["selector"], pod_labels)
    sim_labels = find(docs, "Deployment", SIM_WORKER)["spec"]["template"]["metadata"]["labels"]
    assert not selects(service["spec"]["selector"], sim_labels), "sim pods would get traffic"
    container = server_container(docs)
    ports = {p["name"]: p for p in service["spec"]["ports"]}
    data = config(docs)
    assert ports["http"]["port"] == int(data[PREFIX + "HTTP_PORT"])
    assert ports["grpc"]["port"] == int(data[PREFIX + "GRPC_PORT"])
    assert ports["grpc"].get("appProtocol") == "grpc"
    for port in ports.values():
        assert port_number(container, port["targetPort"]) == port["port"]


def test_hpa_and_pdb(variant: tuple[str, list[Doc]]) -> None:
    name, docs = variant
    server = find(docs, "Deployment", SERVER)
    hpa = find(docs, "HorizontalPodAutoscaler", SERVER)
    assert hpa["apiVersion"] == "autoscaling/v2"
    target = hpa["spec"]["scaleTargetRef"]
    assert (target["kind"], target["name"]) == ("Deployment", SERVER)
    assert [m["resource"]["name"] for m in hpa["spec"]["metrics"]] == ["cpu"]
    replicas = server["spec"]["replicas"]
    assert hpa["spec"]["minReplicas"] == replicas <= hpa["spec"]["maxReplicas"]
    assert server_container(docs)["resources"]["requests"]["cpu"], "HPA needs a CPU request"
    pdb = find(docs, "PodDisruptionBudget", SERVER)
    labels = server["spec"]["template"]["metadata"]["labels"]
    assert selects(pdb["spec"]["selector"]["matchLabels"], labels)
    assert ("minAvailable" in pdb["spec"]) != ("maxUnavailable" in pdb["spec"])
    min_available = pdb["spec"].get("minAvailable", replicas - pdb["spec"].get("maxUnavailable", 0))
    assert min_available < replicas or replicas == 0, f"{name}: the PDB would block every drain"


def test_env_and_security(variant: tuple[str, list[Doc]]) -> None:
    _, docs = variant
    config_maps = {d["metadata"]["name"] for d in docs if d["kind"] == "ConfigMap"}
    for doc in docs:
        if doc["kind"] not in WORKLOADS:
            continue
        spec = pod_spec(doc)
        for container in spec["containers"]:
            where = f"{doc['kind']}/{doc['metadata']['name']}/{container['name']}"
            for source in container.get("envFrom", []):
                if "configMapRef" in source:
                    assert source["configMapRef"]["name"] in config_maps, where
            for env in container.get("env", []):
                assert not env["name"].startswith(PREFIX) or "valueFrom" in env, (
                    f"{where}: put {env['name']} in the ConfigMap"
                )
            security = {**spec.get("securityContext", {}), **container.get("securityContext", {})}
            assert security.get("runAsNonRoot") is True, where
            assert security.get("allowPrivilegeEscalation") is False, where
            assert "resources" in container and "limits" in container["resources"], where
            image_name = split_image(container["image"])[0].rsplit("/", 1)[-1]
            if image_name in OUR_IMAGES:
                assert security.get("runAsUser") == image_uid(), f"{where}: Dockerfile's uid"


def test_overlays(variant: tuple[str, list[Doc]]) -> None:
    name, docs = variant
    server = find(docs, "Deployment", SERVER)
    if name == "base":
        return
    namespaces = [d["metadata"]["name"] for d in docs if d["kind"] == "Namespace"]
    assert namespaces == [server["metadata"]["namespace"]]
    if name == "dev":
        assert server["spec"]["replicas"] == 1
    if name == "prod":
        assert server["spec"]["replicas"] == 3
        assert find(docs, "HorizontalPodAutoscaler", SERVER)["spec"]["maxReplicas"] > 6
        terms = pod_spec(server)["affinity"]["podAntiAffinity"]
        terms = terms["preferredDuringSchedulingIgnoredDuringExecution"]
        labels = server["spec"]["template"]["metadata"]["labels"]
        assert any(
            selects(t["podAffinityTerm"]["labelSelector"]["matchLabels"], labels) for t in terms
        )
        for doc in docs:
            if doc["kind"] in WORKLOADS:
                for container in pod_spec(doc)["containers"]:
                    image, tag = split_image(container["image"])
                    if image.rsplit("/", 1)[-1] in OUR_IMAGES:
                        assert tag not in (None, "latest"), f"prod runs {container['image']}"


# --- compose ---------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def compose() -> Doc:
    docs = load_docs(COMPOSE)
    assert len(docs) == 1
    return docs[0]


def test_compose_builds_real_targets(compose: Doc) -> None:
    targets = set(dockerfile_stages())
    assert {"runtime", "sim"} <= targets
    base_images = {
        split_image(c["image"])[0]
        for d in render(VARIANTS["base"])
        if d["kind"] in WORKLOADS
        for c in pod_spec(d)["containers"]
    }
    for name, service in compose["services"].items():
        build = service.get("build")
        if build is None:
            continue
        assert (COMPOSE.parent / build["context"] / build["dockerfile"]).resolve() == DOCKERFILE
        assert build["target"] in targets, f"{name}: no Dockerfile target {build['target']}"
        image = split_image(service["image"])[0]
        assert OUR_IMAGES.get(image) == build["target"], f"{name}: {image} from {build['target']}"
        assert image in base_images, f"{name}: k8s deploys no {image}"


def test_compose_server(
    compose: Doc, route_status: dict[str, int], monkeypatch: pytest.MonkeyPatch
) -> None:
    server = compose["services"]["server"]
    env = {k: str(v) for k, v in server["environment"].items()}
    for key in env:
        if key.startswith(PREFIX):
            assert key[len(PREFIX) :].lower() in ServiceSettings.model_fields, key
    env[PREFIX + "API_KEYS"] = ""  # ${FFHFLOW_API_KEYS:-} unset
    settings = settings_from({k: v for k, v in env.items() if k.startswith(PREFIX)}, monkeypatch)
    line = [*server.get("entrypoint", dockerfile_entrypoint()), *server["command"]]
    assert parse_ffhflow(line).command == "serve"
    test = " ".join(server["healthcheck"]["test"])
    found = re.search(r"http://127\.0\.0\.1:(\d+)(/[\w/]+)", test)
    assert found, "the healthcheck must GET the server's REST port"
    assert int(found.group(1)) == settings.http_port
    assert found.group(2) == "/v2/health/live" and route_status[found.group(2)] == 200
    published = {int(p.split(":")[-1]) for p in server["ports"]}
    assert {settings.http_port, settings.grpc_port} <= published
    grace = float(server["stop_grace_period"].removesuffix("s"))
    assert grace > settings.drain_timeout_s
    assert settings.worker_threads * settings.intra_op_threads <= float(server["cpus"])
    url = urlsplit(settings.sim_queue_url or "")
    assert url.hostname in compose["services"], "the queue host is a compose service"


def test_compose_sim_worker_and_redis(compose: Doc) -> None:
    services = compose["services"]
    worker = services["sim-worker"]
    args = parse_ffhflow([*worker.get("entrypoint", dockerfile_entrypoint()), *worker["command"]])
    assert args.command == "sim-worker"
    assert args.queue == services["server"]["environment"][PREFIX + "SIM_QUEUE_URL"]
    assert args.workers <= float(worker["cpus"])
    assert float(worker["stop_grace_period"].removesuffix("s")) > args.drain
    # the image inherits a HEALTHCHECK on the REST port, which the worker does not serve
    assert worker.get("healthcheck", {}).get("disable") is True
    redis = services[urlsplit(args.queue).hostname or ""]
    line = redis["command"]
    assert line[0] == "redis-server" and line[line.index("--appendonly") + 1] == "yes"
    assert any(v.endswith(":" + line[line.index("--dir") + 1]) for v in redis["volumes"])


# --- README and image --------------------------------------------------------------------------


def test_readme_documents_every_setting() -> None:
    readme = (DEPLOY / "README.md").read_text(encoding="utf-8")
    for key in config(render(VARIANTS["base"])):
        assert f"`{key}`" in readme, f"deploy/README.md does not document {key}"
    assert "kubectl apply -k deploy/k8s/overlays/prod" in readme


def test_runtime_image_can_reach_the_queue() -> None:
    """The server image has the queue client when the ConfigMap configures a queue."""
    assert PREFIX + "SIM_QUEUE_URL" in config(render(VARIANTS["base"]))
    extras = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"][
        "optional-dependencies"
    ]
    runtime = dockerfile_stages()["runtime"]
    installed: set[str] = set()
    for group in re.findall(r"ffhflow-service\[([\w,]+)\]", runtime):
        for extra in group.split(","):
            installed |= {re.split(r"[<>=\[ ]", req)[0].lower() for req in extras[extra]}
    assert {"huey", "redis"} <= installed
