//! How a measurement enters the pose filter: on time it is applied in place; in the past it is
//! inserted into the history (splitting the odometry step that spans its time) and every later
//! event is re-applied; the channel's verdict is counted and logged.

use super::{Channel, Entry, Event, PoseFilter, UpdateOutcome};
use crate::estimate::EstimateError;
use crate::estimate::adaptive::ChannelOutcome;
use std::time::Duration;
use tracing::{debug, warn};

impl PoseFilter {
    pub(super) fn invalid_input(&mut self, channel: Channel) -> UpdateOutcome {
        self.stats.channel_mut(channel).invalid += 1;
        UpdateOutcome::Invalid
    }

    fn too_old(&mut self, channel: Channel, t: Duration) -> UpdateOutcome {
        self.stats.channel_mut(channel).too_old += 1;
        warn!(
            ?channel,
            valid_at_s = t.as_secs_f64(),
            filter_t_s = self.core.t.as_secs_f64(),
            "estimator: measurement older than the history ignored"
        );
        UpdateOutcome::TooOld
    }

    /// Inserts a measurement at `t` (clamped to the filter time) and replays what follows.
    pub(super) fn measure(&mut self, channel: Channel, t: Duration, event: Event) -> UpdateOutcome {
        let now = self.core.t;
        if t.saturating_add(self.params.history) < now {
            return self.too_old(channel, t);
        }
        let t = t.min(now);
        // On time (nothing stored after t and the filter already at t, the usual case for the
        // 50 Hz heading): apply in place. The general path below gives the same state, but
        // copies the snapshot several times on the way.
        if t == now && self.history.last().is_none_or(|e| e.t <= t) {
            let verdict = self.core.apply(&self.params, t, &event);
            self.push_event(t, event);
            return self.record(channel, t, false, Some(verdict));
        }
        self.history.make_room(2);
        if t < self.history.base_time() {
            return self.too_old(channel, t);
        }
        let i = self.history.index_after(t);
        let delayed = i < self.history.len();
        let prev = self.history.state_before(i);
        let mut at = i;
        if prev.t < t {
            // t falls inside an odometry step: split it with the same rates.
            let Some(&Entry {
                event: Event::Predict(rates),
                ..
            }) = self
                .history
                .find_from(i, |e| matches!(e, Event::Predict(_)))
            else {
                warn!(?channel, "estimator: no odometry step spans the fix time");
                self.stats.channel_mut(channel).invalid += 1;
                return UpdateOutcome::Invalid;
            };
            let split = Entry {
                t,
                event: Event::Predict(rates),
                after: prev,
            };
            if !self.history.insert(i, split) {
                self.stats.channel_mut(channel).invalid += 1;
                return UpdateOutcome::Invalid;
            }
            at = i + 1;
        }
        if !self.history.insert(
            at,
            Entry {
                t,
                event,
                after: prev,
            },
        ) {
            self.stats.channel_mut(channel).invalid += 1;
            return UpdateOutcome::Invalid;
        }
        let params = self.params;
        let mut verdict = None;
        let mut replayed = 0u64;
        self.core = self.history.replay_from(i, |k, t_k, ev, core| {
            let r = core.apply(&params, t_k, ev);
            if k == at {
                verdict = Some(r);
            } else {
                replayed += 1;
            }
        });
        self.stats.replayed_events += replayed;
        self.record(channel, t, delayed, verdict)
    }

    fn record(
        &mut self,
        channel: Channel,
        t: Duration,
        delayed: bool,
        verdict: Option<Result<Option<ChannelOutcome>, EstimateError>>,
    ) -> UpdateOutcome {
        let gate = match channel {
            Channel::Heading => self.params.heading.gate_nis,
            Channel::InsPosition => self.params.ins.gate_nis,
            Channel::Usbl => self.params.usbl.gate_nis,
        };
        let st = self.stats.channel_mut(channel);
        match verdict {
            Some(Ok(Some(ChannelOutcome::Accepted { nis, forced }))) => {
                st.accepted += 1;
                st.delayed += u64::from(delayed);
                if forced {
                    st.forced_accepts += 1;
                    warn!(
                        ?channel,
                        nis, gate, "estimator: re-acquiring after consecutive rejections"
                    );
                }
                UpdateOutcome::Accepted { nis }
            }
            Some(Ok(Some(ChannelOutcome::Rejected { nis }))) => {
                st.rejected_outliers += 1;
                if channel == Channel::Heading {
                    debug!(nis, gate, "estimator: heading outlier rejected");
                } else {
                    warn!(
                        ?channel,
                        nis,
                        gate,
                        valid_at_s = t.as_secs_f64(),
                        "estimator: position outlier rejected"
                    );
                }
                UpdateOutcome::RejectedOutlier { nis }
            }
            Some(Err(e)) => {
                st.invalid += 1;
                warn!(?channel, error = %e, "estimator: update failed; state kept");
                UpdateOutcome::Invalid
            }
            Some(Ok(None)) | None => {
                st.invalid += 1;
                warn!(?channel, "estimator: measurement was not applied");
                UpdateOutcome::Invalid
            }
        }
    }
}
