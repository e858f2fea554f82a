"""The actor service: `config` (ActorConfig, light), `actor` (Actor: the library's actor core
over Zenoh, a weight puller; `make_envs`), `metrics` (its metrics, the core's observer) and
`outbox` (the bounded outbox of chunks). The
package imports none of them, so that `services.actor.config` loads without torch or Zenoh."""
