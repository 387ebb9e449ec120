//! A loaded model on a thread of its own, behind a handle that any thread can hold.
//!
//! The engine's tensors are reference-counted without atomics (`Rc`), so a [`Predictor`] and its
//! [`Device`] stay on the thread that made them. [`PredictorHandle`] is what an application shares
//! instead: it is `Send + Sync + Clone`, builds the device and the predictor on a worker thread, and
//! runs each `predict` there, one request at a time in arrival order. A camera callback and a
//! planner thread can hold clones of one handle and share one loaded model.

use super::Predictor;
use crate::data::sample::DepthMap;
use crate::device::Device;
use crate::error::{Error, Result};
use image::RgbImage;
use std::sync::mpsc;
use std::thread;

/// One request: six views and where to send their depth maps.
type Job = (Vec<RgbImage>, mpsc::Sender<Result<Vec<DepthMap>>>);

/// A [`Predictor`] running on its own thread (see the module docs). Dropping the last clone ends
/// the thread once its queued requests are answered.
#[derive(Clone)]
pub struct PredictorHandle {
    jobs: mpsc::Sender<Job>,
}

impl PredictorHandle {
    /// Starts the worker: it opens a [`Device`] (as [`Device::new`]: `DINO_SD_ADAPTER` picks one)
    /// and calls `build` with it, for example `|dev| Predictor::from_checkpoint(dev, path)`.
    /// Returns once the model is loaded, or with the error that stopped it.
    pub fn spawn<F>(build: F) -> Result<PredictorHandle>
    where
        F: FnOnce(&Device) -> Result<Predictor> + Send + 'static,
    {
        let (jobs, inbox) = mpsc::channel::<Job>();
        let (ready_tx, ready) = mpsc::channel::<Result<()>>();
        thread::Builder::new()
            .name("dino-sd-predictor".into())
            .spawn(move || {
                let predictor = Device::new().and_then(|dev| build(&dev));
                let predictor = match predictor {
                    Ok(p) => {
                        let _ = ready_tx.send(Ok(()));
                        p
                    }
                    Err(e) => {
                        let _ = ready_tx.send(Err(e));
                        return;
                    }
                };
                for (views, reply) in inbox {
                    let _ = reply.send(predictor.predict(&views));
                }
            })
            .map_err(|e| Error::Worker(format!("cannot start it: {e}")))?;
        match ready.recv() {
            Ok(Ok(())) => Ok(PredictorHandle { jobs }),
            Ok(Err(e)) => Err(e),
            Err(_) => Err(worker_gone()),
        }
    }

    /// Depth maps of six views, computed on the worker thread (as [`Predictor::predict`]).
    pub fn predict(&self, views: Vec<RgbImage>) -> Result<Vec<DepthMap>> {
        let (reply, answer) = mpsc::channel();
        self.jobs.send((views, reply)).map_err(|_| worker_gone())?;
        answer.recv().map_err(|_| worker_gone())?
    }
}

fn worker_gone() -> Error {
    Error::Worker("it has stopped (it panicked); start a new PredictorHandle".into())
}
