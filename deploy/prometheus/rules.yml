# Recording rules of a sacmrl training. Rates are rates of sums, so that a learner restart (a
# counter reset) and several learner or worker instances are handled by Prometheus.
#
# "Collision" follows sacmrl_sim::Outcome::is_collision: a vessel collision, an obstacle
# collision or leaving the area. Rates are over policy-vessel episodes (sacmrl_episodes_total);
# the success rate is over scenario episodes (every policy vessel reached its goal), like the
# learner's GetStatus.
groups:
  - name: sacmrl
    rules:
      - record: sacmrl:collision_rate:5m
        expr: >
          sum(rate(sacmrl_episodes_total{outcome=~"vessel_collision|obstacle_collision|out_of_area"}[5m]))
          / sum(rate(sacmrl_episodes_total[5m]))
      - record: sacmrl:collision_rate_by_outcome:5m
        expr: >
          sum by (outcome) (rate(sacmrl_episodes_total[5m]))
          / ignoring(outcome) group_left sum(rate(sacmrl_episodes_total[5m]))
      - record: sacmrl:success_rate:5m
        expr: >
          sum(rate(sacmrl_scenario_successes_total[5m]))
          / sum(rate(sacmrl_scenario_episodes_total[5m]))
      - record: sacmrl:vessel_steps:rate1m
        expr: sum(rate(sacmrl_vessel_steps_total[1m]))
      - record: sacmrl:worker_vessel_steps:rate1m
        expr: sum by (instance) (rate(sacmrl_worker_vessel_steps_total[1m]))
      - record: sacmrl:meta_rollouts:rate1m
        expr: sum by (transport) (rate(sacmrl_meta_rollouts_total[1m]))
      - record: sacmrl:trajectory_bytes:rate1m
        expr: sum by (transport) (rate(sacmrl_trajectory_bytes_total[1m]))
      - record: sacmrl:updates:rate5m
        expr: sum(rate(sacmrl_learner_updates_total[5m]))
      - record: sacmrl:rejected:rate5m
        expr: sum by (reason) (rate(sacmrl_rejected_total[5m]))
      - record: sacmrl:stale_dropped:rate5m
        expr: sum(rate(sacmrl_stale_dropped_total[5m]))
      - record: sacmrl:policy_lag:p50_5m
        expr: histogram_quantile(0.5, sum by (le) (rate(sacmrl_policy_lag_bucket[5m])))
      - record: sacmrl:policy_lag:p95_5m
        expr: histogram_quantile(0.95, sum by (le) (rate(sacmrl_policy_lag_bucket[5m])))
      - record: sacmrl:workers_connected
        expr: sum(sacmrl_workers_connected)
      - record: sacmrl:leases:rate5m
        expr: sum(rate(sacmrl_scheduler_leases_issued_total[5m]))
      - record: sacmrl:leases_expired:rate5m
        expr: sum(rate(sacmrl_scheduler_leases_expired_total[5m]))
