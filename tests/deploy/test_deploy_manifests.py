"""deploy/: the Kubernetes overlays render (`kubectl kustomize`) and every object validates
against the Kubernetes schemas (kubernetes-validate, offline); every container command of
Kubernetes and compose parses with the real `vtt` argument parser; the roles agree with
each other (run, task, router, replay min-size = learner min-steps, network shapes); every
file a container is told to read is mounted; the compose file names its services."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest

yaml = pytest.importorskip("yaml", reason="PyYAML is not installed (pip install -e '.[dev]')")

REPO = Path(__file__).resolve().parents[2]
DEPLOY = REPO / "deploy"
K8S = DEPLOY / "k8s"
OVERLAYS = sorted(p.parent.name for p in (K8S / "overlays").glob("*/kustomization.yaml"))
K8S_VERSION = "1.32"  # the schemas the rendered objects must satisfy (kubectl's client here)
WORKLOADS = ("Deployment", "StatefulSet", "DaemonSet", "Job")
ROLES = ("router", "replay", "learner", "actor")


# ---------------------------------------------------------------------------- helpers


def vtt_parser():
    from services.cli import build_parser, discover

    return build_parser(discover())


def parse_vtt(argv: list[str]):
    """argv (after `vtt`) through the real parser; a parse error fails with its message."""
    import contextlib
    import io

    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):
            return vtt_parser().parse_args(argv)
    except SystemExit as exc:
        pytest.fail(f"vtt {' '.join(argv)}\n  does not parse ({exc.code}): {err.getvalue()}")


def vtt_argv(command: list[str], args: list[str]) -> list[str]:
    """A container's argv as `vtt` sees it: the image's entrypoint is `vtt`, and
    deploy/docker/vtt-actor runs `vtt actor --actor-id <host> --seed <n> --seed-stream <t>
    ARGS`."""
    full = [*command, *args]
    assert full, "a container with neither command nor args"
    head, rest = full[0], full[1:]
    if head == "vtt":
        return rest
    if head == "vtt-actor":
        return ["actor", "--actor-id", "vtt-actor-5d8f7c-x2k9p", "--seed", "12345",
                "--seed-stream", "1797400000", *rest]
    pytest.fail(f"container runs {head!r}, not vtt or vtt-actor")


def option(argv: list[str], flag: str, default=None):
    """The last value of `flag` in argv (argparse's rule for a repeated option)."""
    values = [argv[i + 1] for i, a in enumerate(argv[:-1]) if a == flag]
    return values[-1] if values else default


def options(argv: list[str], flag: str) -> list[str]:
    return [argv[i + 1] for i, a in enumerate(argv[:-1]) if a == flag]


def role_of(argv: list[str]) -> str:
    return argv[0]


# ---------------------------------------------------------------------------- Kubernetes


def kustomize(path: Path) -> list[dict]:
    kubectl = shutil.which("kubectl")
    if kubectl is None:
        pytest.skip("kubectl is not on PATH")
    # kustomize's default load restrictor, as `kubectl apply -k` uses it
    r = subprocess.run([kubectl, "kustomize", str(path)], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, f"kubectl kustomize {path}:\n{r.stderr}"
    return [d for d in yaml.safe_load_all(r.stdout) if d]


@pytest.fixture(scope="module", params=OVERLAYS)
def rendered(request) -> tuple[str, list[dict]]:
    return request.param, kustomize(K8S / "overlays" / request.param)


def test_overlays_exist():
    assert {"cpu", "gpu", "tls"} <= set(OVERLAYS), OVERLAYS


def test_every_object_validates_against_the_kubernetes_schemas(rendered):
    kv = pytest.importorskip("kubernetes_validate",
                             reason="kubernetes-validate is not installed (the dev extra)")
    name, objects = rendered
    kinds = {o["kind"] for o in objects}
    assert {"Namespace", "ConfigMap", "Service", "Deployment", "StatefulSet",
            "PersistentVolumeClaim"} <= kinds, (name, kinds)
    for obj in objects:
        try:
            kv.validate(obj, K8S_VERSION, strict=True)
        except kv.ValidationError as exc:
            pytest.fail(f"{name}: {obj['kind']}/{obj['metadata']['name']}: {exc.message} "
                        f"at {'/'.join(map(str, exc.path))}")


def _by_kind(objects, kind):
    return {o["metadata"]["name"]: o for o in objects if o["kind"] == kind}


def _config_maps(objects) -> dict[str, dict]:
    return {name: o.get("data", {}) for name, o in _by_kind(objects, "ConfigMap").items()}


def _env(container: dict, config_maps: dict) -> dict[str, str]:
    """A container's environment as the kubelet builds it (envFrom, then env)."""
    env: dict[str, str] = {}
    for src in container.get("envFrom", []):
        ref = src.get("configMapRef")
        assert ref, f"envFrom other than configMapRef: {src}"
        assert ref["name"] in config_maps, f"envFrom names no rendered ConfigMap: {ref}"
        env.update(config_maps[ref["name"]])
    for var in container.get("env", []):
        if "value" in var:
            env[var["name"]] = var["value"]
        elif "fieldRef" in var.get("valueFrom", {}):
            assert var["valueFrom"]["fieldRef"]["fieldPath"] == "metadata.name", var
            env[var["name"]] = "vtt-actor-5d8f7c-x2k9p"
        elif "configMapKeyRef" in var.get("valueFrom", {}):
            ref = var["valueFrom"]["configMapKeyRef"]
            env[var["name"]] = config_maps[ref["name"]][ref["key"]]
    return env


def _expand(value: str, env: dict[str, str]) -> str:
    """Kubernetes' $(VAR) expansion in command/args; an unknown variable fails the test."""
    def sub(m):
        assert m.group(1) in env, f"$({m.group(1)}) is not in the container's environment"
        return env[m.group(1)]

    return re.sub(r"\$\((\w+)\)", sub, value)


def _mounted_files(pod: dict, container: dict, config_maps: dict) -> set[str]:
    """Paths of the files a container sees through its configMap and secret volumes."""
    volumes = {v["name"]: v for v in pod.get("volumes", [])}
    files: set[str] = set()
    for mount in container.get("volumeMounts", []):
        vol = volumes.get(mount["name"])
        if vol is None:
            continue  # a volumeClaimTemplate of a StatefulSet
        src = vol.get("configMap") or vol.get("secret")
        if src is None:
            continue
        if src.get("items"):
            paths = [i["path"] for i in src["items"]]
        else:
            assert "configMap" in vol, f"secret {vol['name']} without items: paths unknown"
            paths = list(config_maps[src["name"]])
        files |= {f"{mount['mountPath'].rstrip('/')}/{p}" for p in paths}
    return files


def containers(objects) -> list[tuple[dict, dict, dict, list[str]]]:
    """(workload, pod spec, container, vtt argv) for every workload container."""
    config_maps = _config_maps(objects)
    out = []
    for obj in objects:
        if obj["kind"] not in WORKLOADS:
            continue
        pod = obj["spec"]["template"]["spec"]
        for c in pod["containers"]:
            env = _env(c, config_maps)
            argv = vtt_argv([_expand(a, env) for a in c.get("command", [])],
                            [_expand(a, env) for a in c.get("args", [])])
            out.append((obj, pod, c, argv))
    return out


def test_every_container_command_parses_with_the_vtt_parser(rendered):
    name, objects = rendered
    found = set()
    for obj, _pod, _c, argv in containers(objects):
        args = parse_vtt(argv)
        assert args.command == role_of(argv)
        found.add(role_of(argv))
        if role_of(argv) != "router":  # a Zenoh client of the router (the replay's default
            assert args.connect, argv  # mode is peer: it must say client)
            assert args.mode == "client" or (args.mode is None and role_of(argv) != "replay"), (
                obj["metadata"]["name"], argv)
    assert found == set(ROLES), (name, found)


def test_every_file_a_container_reads_is_mounted(rendered):
    import zenoh

    name, objects = rendered
    config_maps = _config_maps(objects)
    for obj, pod, c, argv in containers(objects):
        files = _mounted_files(pod, c, config_maps)
        configs = [v for f in ("--config", "--zenoh-config") for v in options(argv, f)]
        for path in configs:
            assert path in files, f"{name}: {obj['metadata']['name']} reads {path}, not mounted"
            zc = zenoh.Config.from_file(str(DEPLOY / "zenohd" / Path(path).name))
            tls = json.loads(zc.get_json("transport/link/tls"))
            # the router listens on tls/ only with its certificate; clients present theirs
            for key in ("root_ca_certificate", "listen_certificate", "listen_private_key",
                        "connect_certificate", "connect_private_key"):
                if tls.get(key):
                    assert tls[key] in files, (
                        f"{name}: {obj['metadata']['name']}: {Path(path).name} names "
                        f"{tls[key]} ({key}), which is not mounted; mounted: {sorted(files)}")


def test_the_roles_agree(rendered):
    name, objects = rendered
    argvs = {role_of(a): a for _o, _p, _c, a in containers(objects)}
    replay, learner, actor = argvs["replay"], argvs["learner"], argvs["actor"]
    for flag in ("--run", "--task"):
        assert option(replay, flag) == option(learner, flag) == option(actor, flag), flag
    endpoints = {tuple(options(a, "--connect")) for a in (replay, learner, actor)}
    assert len(endpoints) == 1, endpoints
    (endpoint,) = endpoints.pop()
    router = _by_kind(objects, "Service")["vtt-router"]
    assert endpoint.split("/")[1] == f"vtt-router:{router['spec']['ports'][0]['port']}"
    tls = any("router-tls" in v for v in options(argvs["router"], "--config"))
    assert endpoint.startswith("tls/" if tls else "tcp/"), (name, endpoint)
    assert option(replay, "--min-size") == option(learner, "--min-steps"), (
        "the replay's --min-size must equal the learner's --min-steps (docs/OPERATIONS.md)")
    for flag in ("--preset", "--fusion"):
        assert option(learner, flag) == option(actor, flag), flag
    assert options(learner, "--set") == options(actor, "--set")


def test_metrics_port_probes_and_scrape_annotations(rendered):
    name, objects = rendered
    for obj, _pod, c, argv in containers(objects):
        ports = {p["name"]: p["containerPort"] for p in c.get("ports", [])}
        assert c.get("resources", {}).get("requests"), f"{obj['metadata']['name']}: no requests"
        for probe in ("readinessProbe", "livenessProbe"):
            assert probe in c, f"{name}: {obj['metadata']['name']} has no {probe}"
        if role_of(argv) == "router":
            assert c["readinessProbe"]["tcpSocket"]["port"] in ports
            continue
        port = int(option(argv, "--metrics-port"))
        assert option(argv, "--metrics-addr") == "0.0.0.0"
        assert ports["metrics"] == port
        for probe in ("startupProbe", "readinessProbe", "livenessProbe"):
            get = c[probe]["httpGet"]
            assert get["path"] == "/metrics" and get["port"] in ("metrics", port), (probe, get)
        notes = obj["spec"]["template"]["metadata"].get("annotations", {})
        assert notes.get("prometheus.io/scrape") == "true"
        assert int(notes["prometheus.io/port"]) == port and notes["prometheus.io/path"] == "/metrics"


def test_overlays_do_what_they_say():
    def get(overlay):
        objs = kustomize(K8S / "overlays" / overlay)
        return objs, {role_of(a): (o, c, a) for o, _p, c, a in containers(objs)}

    cpu, cpu_roles = get("cpu")
    assert cpu_roles["actor"][0]["spec"]["replicas"] >= 2
    assert option(cpu_roles["learner"][2], "--device", "cpu") == "cpu"
    replay = _by_kind(cpu, "StatefulSet")["vtt-replay"]
    (claim,) = replay["spec"]["volumeClaimTemplates"]
    mount = {m["name"]: m["mountPath"] for m in cpu_roles["replay"][1]["volumeMounts"]}
    assert option(cpu_roles["replay"][2], "--data-dir").startswith(mount[claim["metadata"]["name"]])
    dash = next(d for n, d in _config_maps(cpu).items() if n.startswith("vtt-grafana-dashboard"))
    assert json.loads(dash["vtt-slac.json"]) == json.loads(
        (DEPLOY / "grafana" / "vtt-slac.json").read_text())

    gpu, gpu_roles = get("gpu")
    learner = gpu_roles["learner"]
    assert option(learner[2], "--device") == "cuda"
    assert learner[1]["resources"]["limits"]["nvidia.com/gpu"] == "1"
    assert learner[1]["image"].endswith(":cuda") and gpu_roles["actor"][1]["image"].endswith(":cpu")

    tls, tls_roles = get("tls")
    assert option(tls_roles["router"][2], "--config").endswith("router-tls.json5")
    for role in ("replay", "learner", "actor"):
        assert option(tls_roles[role][2], "--zenoh-config").endswith("client-tls.json5")
    # the learner signs with the key the actors check, both read from one mounted secret
    keys = {role: option(tls_roles[role][2], "--weights-key") for role in ("learner", "actor")}
    assert keys["learner"] and keys["learner"] == keys["actor"], keys
    pods = {role_of(a): (p, c) for _o, p, c, a in containers(tls)}
    for role in ("learner", "actor"):
        pod, container = pods[role]
        assert keys[role] in _mounted_files(pod, container, _config_maps(tls)), role
        (vol,) = [v for v in pod["volumes"] if v["name"] == "weights-key"]
        assert vol["secret"]["secretName"] == "vtt-weights-key"
    assert option(cpu_roles["actor"][2], "--weights-key") is None  # sim actors warn there


# ---------------------------------------------------------------------------- compose


def _interpolate(value: str, env: dict[str, str]) -> str:
    """Compose's ${VAR:-default} / ${VAR} / $$ interpolation."""
    def sub(m):
        if m.group(0) == "$$":
            return "$"
        name, default = m.group(1) or m.group(3), m.group(2)
        return env.get(name) or (default if default is not None else "")

    return re.sub(r"\$\$|\$\{(\w+)(?::-([^}]*))?\}|\$(\w+)", sub, value)


@pytest.fixture(scope="module")
def compose() -> dict:
    return yaml.safe_load((DEPLOY / "compose.yaml").read_text())


def compose_argv(service: dict) -> list[str]:
    entry = service.get("entrypoint", ["vtt"])
    command = service.get("command", [])
    assert isinstance(entry, list) and isinstance(command, list), "use exec (list) forms"
    env: dict[str, str] = {}
    return vtt_argv([_interpolate(a, env) for a in entry],
                    [_interpolate(a, env) for a in command])


def test_compose_names_its_services(compose):
    assert set(compose["services"]) >= {"router", "replay", "learner", "actor", "prometheus",
                                        "grafana"}, sorted(compose["services"])
    actor = compose["services"]["actor"]
    # `--scale actor=N`: no fixed name, no host port, an id per container
    assert "container_name" not in actor and "ports" not in actor
    assert actor["entrypoint"] == ["vtt-actor"]


def test_every_compose_command_parses_with_the_vtt_parser(compose):
    roles = {}
    for name in ROLES:
        argv = compose_argv(compose["services"][name])
        args = parse_vtt(argv)
        assert args.command == name
        roles[name] = argv
    replay, learner, actor = roles["replay"], roles["learner"], roles["actor"]
    assert option(replay, "--min-size") == option(learner, "--min-steps")
    for flag in ("--run", "--task"):
        assert option(replay, flag) == option(learner, flag) == option(actor, flag), flag
    assert options(replay, "--connect") == options(learner, "--connect") == ["tcp/router:7447"]
    assert options(actor, "--connect") == ["tcp/router:7447"]
    assert option(replay, "--mode") == "client"
    # the learner signs with the key the actors check: made once by the weights-key service
    key = option(learner, "--weights-key")
    assert key and option(actor, "--weights-key") == key
    maker = compose["services"]["weights-key"]
    assert parse_vtt(compose_argv(maker)).if_missing and compose_argv(maker)[-1] == key
    for name in ("learner", "actor"):
        service = compose["services"][name]
        assert service["depends_on"]["weights-key"]["condition"] == \
            "service_completed_successfully"
        assert f"weights-key:{Path(key).parent}:ro" in service["volumes"], name
    # the replay's segment log and the learner's checkpoints are on named volumes
    volumes = set(compose.get("volumes", {}))
    for name, flag in (("replay", "--data-dir"), ("learner", "--run-dir")):
        mounts = dict(m.split(":", 1)[::-1] for m in compose["services"][name]["volumes"])
        path = option(roles[name], flag)
        assert any(path.startswith(t) and s in volumes for t, s in mounts.items()), (name, mounts)
    router_cfg = option(roles["router"], "--config")
    assert router_cfg.startswith("/app/deploy/") and (
        DEPLOY / router_cfg.removeprefix("/app/deploy/")).is_file()


def test_compose_monitoring_files_exist(compose):
    for name in ("prometheus", "grafana"):
        for mount in compose["services"][name]["volumes"]:
            src = mount.split(":")[0]
            if src.startswith("./"):
                assert (DEPLOY / src).exists(), f"{name} mounts {src}, which does not exist"
    prom = yaml.safe_load((DEPLOY / "prometheus" / "compose.yml").read_text())
    jobs = {j["job_name"]: j for j in prom["scrape_configs"]}
    for role in ("replay", "learner", "actor"):
        (sd,) = jobs[f"vtt-{role}"]["dns_sd_configs"]
        assert sd["names"] == [role] and sd["port"] == int(option(
            compose_argv(compose["services"][role]), "--metrics-port"))
    dash = json.loads((DEPLOY / "grafana" / "vtt-slac.json").read_text())
    names = {v["name"] for v in dash["templating"]["list"] if v["type"] == "datasource"}
    assert "DS_PROMETHEUS" in names, "provisioned dashboards need a datasource variable"
    ds = yaml.safe_load((DEPLOY / "grafana/provisioning/datasources/prometheus.yml").read_text())
    assert ds["datasources"][0]["type"] == "prometheus"


def test_compose_config_validates_with_docker_compose():
    docker = shutil.which("docker")
    if docker is None or subprocess.run([docker, "compose", "version"],
                                        capture_output=True).returncode != 0:
        pytest.skip("docker compose is not installed here")
    r = subprocess.run([docker, "compose", "-f", str(DEPLOY / "compose.yaml"), "config", "-q"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr


# ---------------------------------------------------------------------------- image


def test_dockerfile_copies_what_exists_and_the_actor_wrapper_runs():
    text = (DEPLOY / "Dockerfile").read_text()
    for src in re.findall(r"^COPY (?!--from)(\S+)", text, flags=re.M):
        assert (REPO / src).exists(), f"Dockerfile copies {src}, which does not exist"
    assert re.search(r'^ENTRYPOINT \["vtt"\]', text, flags=re.M)
    assert "ARG VARIANT=cpu" in text and "cuda)" in text
    wrapper = DEPLOY / "docker" / "vtt-actor"
    assert os.access(wrapper, os.X_OK)
    env = dict(os.environ, PATH=f"{Path(os.sys.executable).parent}:{os.environ['PATH']}",
               VTT_ACTOR_ID="vtt-actor-7d9f-abcde")
    r = subprocess.run(["sh", "-x", str(wrapper), "--run", "r1", "--help"], env=env,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("usage: vtt actor")
    assert re.search(r"exec vtt actor --actor-id vtt-actor-7d9f-abcde --seed \d+ "
                     r"--seed-stream \d+ --run r1",
                     r.stderr), r.stderr


def check_pacing_is_the_recipes(where: str, replay: list[str], learner: list[str]) -> None:
    """The replay's limiter figures in a deploy file are what the learning recipe gives for its
    learner's agent (services/run_spec.py's LEARN_RECIPE, services.run_spec.replay_pacing), so
    nobody works them out by hand."""
    from services.builder import CHUNK_STEPS, agent_config, parse_overrides
    from services.run_spec import LEARN_RECIPE, replay_pacing

    r, learn = parse_vtt(replay), parse_vtt(learner)
    agent = agent_config(learn.preset, learn.fusion, learn.task,
                         overrides=parse_overrides(learn.overrides))
    paced = replay_pacing(agent, LEARN_RECIPE["updates_per_step"], learn.min_steps, CHUNK_STEPS)
    assert learn.min_steps == LEARN_RECIPE["min_steps"], where
    assert learn.pretrain == LEARN_RECIPE["pretrain"], where
    assert (r.min_size, r.samples_per_insert) == (paced["min_size"],
                                                  paced["samples_per_insert"]), (where, paced)
    # with no --error-buffer the replay sizes its own (large enough for any insert)
    assert r.error_buffer is None or r.error_buffer >= paced["error_buffer"], (where, paced)


def test_kubernetes_pacing_is_the_learning_recipes(rendered):
    name, objects = rendered
    argvs = {role_of(a): a for _o, _p, _c, a in containers(objects)}
    check_pacing_is_the_recipes(name, argvs["replay"], argvs["learner"])


def test_compose_pacing_is_the_learning_recipes(compose):
    services = compose["services"]
    check_pacing_is_the_recipes("compose", compose_argv(services["replay"]),
                                compose_argv(services["learner"]))
