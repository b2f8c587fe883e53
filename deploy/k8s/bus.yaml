# How every service joins the bus (as a Zenoh client of the router), and the router's own
# configuration: the same file as deploy/zenoh/zenohd.json5 (a test keeps them equal).
apiVersion: v1
kind: ConfigMap
metadata:
  name: rebartie-bus
  labels: {app.kubernetes.io/part-of: rebartie}
data:
  REBARTIE_BUS__MODE: client
  REBARTIE_BUS__CONNECT: '["tcp/zenohd:7447"]'
  REBARTIE_BUS__MULTICAST_SCOUTING: "false"
---
apiVersion: v1
kind: ConfigMap
metadata:
  name: zenohd-config
  labels: {app.kubernetes.io/part-of: rebartie}
data:
  zenohd.json5: |
    // The rebartie Zenoh router (zenohd -c zenohd.json5). Services join it as clients
    // (REBARTIE_BUS__MODE=client, REBARTIE_BUS__CONNECT='["tcp/zenohd:7447"]'); multicast
    // scouting is off because it does not cross container networks or most site networks.
    // Routers on other machines mesh by listing each other under connect/endpoints.
    {
      mode: "router",
      listen: { endpoints: ["tcp/0.0.0.0:7447"] },
      connect: { endpoints: [] },
      scouting: {
        multicast: { enabled: false },
        gossip: { enabled: true },
      },
      // the REST plugin answers the container healthcheck (GET /@/*/router) on port 8000
      plugins_loading: { enabled: true },
      plugins: { rest: { http_port: 8000 } },
    }
