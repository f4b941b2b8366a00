//! Plant deployment on PostgreSQL: two service instances on one database (the same request
//! sent to both at the same moment is stored once and answered alike), a cell's SQLite
//! history copied into PostgreSQL and back with equal content (and a second copy copying
//! nothing), and retention by dropping whole partitions. Every database is a fresh one of
//! the throwaway cluster of `common::postgres`.

mod common;

use common::client::{CELL, Client};
use holesight::store::sqlite::OpenMode;
use holesight::store::{
    ImageStore, Images, InspectionRecord, InspectionStore, Numbers, PgStore, RequestKey, SqliteStore,
    StoredCalibration, StoredInspection,
};
use holesight::time::UtcTime;
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::{Arc, Barrier};
use std::time::Duration;

fn post(client: &Client, k: usize, request_id: &str, serial: &str) -> common::http::Response {
    let c = common::captures::ph001();
    let meta = c.meta(k, request_id, "cell-A", serial);
    client.post(&[("laser", &c.laser[k]), ("led", &c.led[k]), ("meta", &meta)], CELL)
}

fn items(client: &Client) -> Vec<Value> {
    client.get("/v1/inspections?limit=1000").json()["items"].as_array().unwrap().clone()
}

#[test]
fn two_instances_on_one_database_store_a_request_sent_to_both_at_once_exactly_once() {
    let Some(cluster) = common::postgres::cluster() else { return };
    let url = cluster.database("two");
    let dir = common::temp_dir("plant-two");
    for sub in ["a", "b"] {
        std::fs::create_dir_all(dir.join(sub)).unwrap();
    }
    let a = Client::start(&dir.join("a"), &url, "");
    let b = Client::start(&dir.join("b"), &url, "");
    for client in [&a, &b] {
        let ready = client.get("/readyz").json();
        assert_eq!(
            (ready["database"].as_str(), ready["images"].as_str()),
            (Some("postgresql"), Some("the database's images table"))
        );
    }
    // Parts through either instance.
    for k in 0..common::captures::POSES {
        let via = if k % 2 == 0 { &a } else { &b };
        let r = post(via, k, &format!("part-{k}"), &format!("S-{k}"));
        assert_eq!(r.status, 201, "{}", r.text());
    }
    // The same request to both at the same moment, again and again.
    const RACES: usize = 6;
    let (a, b) = (Arc::new(a), Arc::new(b));
    for race in 0..RACES {
        let barrier = Arc::new(Barrier::new(2));
        let answers: Vec<_> = [Arc::clone(&a), Arc::clone(&b)]
            .into_iter()
            .map(|client| {
                let barrier = Arc::clone(&barrier);
                std::thread::spawn(move || {
                    let c = common::captures::ph001();
                    let k = race % common::captures::POSES;
                    let meta = c.meta(k, &format!("race-{race}"), "cell-A", &format!("R-{race}"));
                    let parts = [("laser", &c.laser[k][..]), ("led", &c.led[k][..]), ("meta", &meta[..])];
                    barrier.wait();
                    client.post(&parts, CELL)
                })
            })
            .collect::<Vec<_>>()
            .into_iter()
            .map(|h| h.join().unwrap())
            .collect();
        assert_eq!((answers[0].status, answers[1].status), (201, 201), "{} / {}", answers[0].text(), answers[1].text());
        assert_eq!(answers[0].json(), answers[1].json(), "race {race}: both answers are the stored original");
    }
    // The races met in the database: the second insert of a key was refused by the key's
    // unique constraint (then answered with the stored original), not merely found first.
    let refused = cluster.log().matches("request_keys_pkey").count();
    assert!(refused >= 1, "no race reached the unique constraint:\n{}", cluster.log());
    eprintln!("{refused} of {RACES} races met at the unique constraint");
    let stored = items(&a);
    assert_eq!(stored.len(), common::captures::POSES + RACES, "one inspection per request");
    for race in 0..RACES {
        let n = stored.iter().filter(|i| i["request_id"] == format!("race-{race}")).count();
        assert_eq!(n, 1, "race-{race} stored once");
    }
    assert_eq!(a.get("/v1/inspections?limit=1000").body, b.get("/v1/inspections?limit=1000").body, "one history");
    // Both instances read every image, whichever stored it.
    for item in &stored {
        let path = format!("/v1/inspections/{}/images/laser", item["id"]);
        assert_eq!(a.get(&path).body, b.get(&path).body);
        assert_eq!(a.get(&path).status, 200);
    }
}

/// Everything a store holds, by request key: the record, the body without its id, and the
/// bytes of both images (`None` when no longer kept).
type Content = BTreeMap<RequestKey, (InspectionRecord, Value, Option<Vec<u8>>, Option<Vec<u8>>)>;

async fn content(store: &dyn InspectionStore, images: &Images) -> Content {
    let rows: Vec<StoredInspection> = store.after(0, 10_000).await.unwrap();
    let mut out = Content::new();
    for r in rows {
        let mut body: Value = serde_json::from_str(&r.response_json).unwrap();
        assert_eq!(body["id"], r.id, "the body names its row");
        body.as_object_mut().unwrap().remove("id");
        let laser = images.get(&r.record.laser_sha256).await.unwrap();
        let led = images.get(&r.record.led_sha256).await.unwrap();
        out.insert(r.record.key.clone(), (r.record, body, laser, led));
    }
    out
}

fn db_copy(from: &str, to: &str) -> String {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_holesight"))
        .args(["db", "copy", "--from", from, "--to", to])
        .current_dir(common::root())
        .output()
        .unwrap();
    assert!(out.status.success(), "db copy {from} {to}: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout).into_owned()
}

#[test]
fn a_sqlite_history_copies_into_postgres_and_back_with_equal_content_and_only_once() {
    let Some(cluster) = common::postgres::cluster() else { return };
    let dir = common::temp_dir("plant-copy");
    let cell_db = dir.join("cell/holesight.db");
    for sub in ["other", "served"] {
        std::fs::create_dir_all(dir.join(sub)).unwrap();
    }
    // A cell's history: its parts, a re-measured part and a refused capture.
    let client = Client::start(&dir, &cell_db, "");
    for k in 0..common::captures::POSES {
        assert_eq!(post(&client, k, &format!("req-{k}"), &format!("S-{k}")).status, 201);
    }
    assert_eq!(post(&client, 1, "req-again", "S-0").status, 201);
    let c = common::captures::ph001();
    let black = holesight::vision::Gray::new(1300, 1030, 3.0, 255.0).to_png_8bit();
    let refused =
        client.post(&[("laser", &black), ("led", &c.led[0]), ("meta", &c.meta(0, "req-black", "cell-A", "S-9"))], CELL);
    assert_eq!(refused.status, 422);
    client.server.stop();
    let n = common::captures::POSES + 2;

    let plant = cluster.database("plant");
    // The plant database already holds another cell's inspection (ids are the target's), and
    // one of this cell's requests, retried against the plant before the copy: the same content,
    // stored at its own time.
    let other = Client::start(&dir.join("other"), &plant, "");
    let meta = c.meta(0, "other-0", "cell-B", "S-B");
    assert_eq!(other.post(&[("laser", &c.laser[0]), ("led", &c.led[0]), ("meta", &meta)], CELL).status, 201);
    assert_eq!(post(&other, 0, "req-0", "S-0").status, 201);
    other.server.stop();
    let retried = RequestKey { cell: "cell-A".into(), request_id: "req-0".into() };

    let sqlite_url = format!("sqlite:{}", cell_db.display());
    let first = db_copy(&sqlite_url, &plant);
    let want = format!("{n} inspections in the source: {} copied, 1 already in the target", n - 1);
    assert!(first.contains(&want), "{first}");
    assert!(first.contains(&format!("verified: {n} inspections")), "{first}");
    let second = db_copy(&sqlite_url, &plant);
    assert!(
        second.contains(&format!("{n} inspections in the source: 0 copied, {n} already in the target")),
        "{second}"
    );
    let back_db = dir.join("back/holesight.db");
    let back = db_copy(&plant, &format!("sqlite:{}", back_db.display()));
    assert!(back.contains(&format!("{} inspections in the source: {} copied", n + 1, n + 1)), "{back}");
    assert!(back.contains(&format!("verified: {} inspections", n + 1)), "{back}");

    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
    rt.block_on(async {
        let open_sqlite = async |db: &Path| {
            let store = SqliteStore::open(db, OpenMode::ReadOnly).await.unwrap();
            let images = Images::Folder(ImageStore::existing(&db.parent().unwrap().join("images")).unwrap());
            content(&store, &images).await
        };
        let mut original = open_sqlite(&cell_db).await;
        let mut returned = open_sqlite(&back_db).await;
        let pg = PgStore::open(&plant, OpenMode::ReadOnly).await.unwrap();
        let mut in_plant = content(&pg, &Images::Database(pg.clone())).await;
        assert_eq!(original.len(), n);
        assert!(original.values().all(|(_, _, laser, led)| laser.is_some() && led.is_some()), "every image kept");
        let cell_b = in_plant.keys().find(|k| k.cell == "cell-B").cloned().unwrap();
        in_plant.remove(&cell_b);
        returned.remove(&cell_b);
        // The retried request is the plant's own row: the same content, not copied.
        let (mine, plants) = (original.remove(&retried).unwrap(), in_plant.remove(&retried).unwrap());
        assert_eq!(mine.0.content_hash, plants.0.content_hash);
        assert_ne!(mine.0.created_at, plants.0.created_at, "stored at its own time, and kept");
        assert_eq!(returned.remove(&retried).unwrap().0, plants.0, "the plant's row came back");
        assert!(original == in_plant, "SQLite → PostgreSQL: equal records, bodies and images");
        assert!(original == returned, "and back: equal again");
        let calibration_hash = &original.values().next().unwrap().0.calibration_hash;
        assert!(pg.calibration(calibration_hash).await.unwrap().is_some(), "the calibration came along");
    });
    // The plant's history serves the copied inspections.
    let served = Client::start(&dir.join("served"), &plant, "");
    assert_eq!(items(&served).len(), n + 1);
}

fn record(request_id: &str, at: UtcTime) -> InspectionRecord {
    InspectionRecord {
        key: RequestKey { cell: "c1".into(), request_id: request_id.into() },
        content_hash: "h".into(),
        created_at: at,
        feature: "PH001".into(),
        part_serial: Some(request_id.into()),
        verdict: holesight::inspect::Verdict::Pass,
        meta_json: "{}".into(),
        calibration_hash: "cal".into(),
        tolerances: None,
        method: holesight::measure::Method::Robust,
        software_version: "test".into(),
        laser_sha256: "a".repeat(64),
        led_sha256: "b".repeat(64),
        numbers: Some(Numbers::default()),
    }
}

#[test]
fn retention_drops_whole_months_of_inspections_and_whole_days_of_images() {
    let Some(cluster) = common::postgres::cluster() else { return };
    let url = cluster.database("retention");
    let day = Duration::from_secs(86_400);
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
    rt.block_on(async {
        let store = PgStore::open(&url, OpenMode::Migrate).await.unwrap();
        let now = UtcTime::now();
        let old = UtcTime::from_millis(now.as_millis() - 200 * 86_400_000).unwrap();
        store.make_partitions(old).await.unwrap();
        let cal = StoredCalibration { sensor_toml: "s".into(), urdf: "u".into() };
        store.put_calibration("cal", &cal).await.unwrap();
        // Older than the retention, but in the month that holds the cutoff (unless the cutoff
        // is in a month's first minute): that month is not wholly expired, and stays whole.
        let cutoff = UtcTime::from_millis(now.as_millis() - 90 * 86_400_000).unwrap();
        let straddling = UtcTime::from_millis(cutoff.as_millis() - 60_000).unwrap();
        let same_month = straddling.to_stored()[..7] == cutoff.to_stored()[..7];
        for (id, at) in [("old", old), ("new", now), ("straddling", straddling)] {
            store.insert(&record(id, at), &|id| Ok(format!("{{\"id\":{id}}}"))).await.unwrap();
        }
        let month = |t: UtcTime| format!("inspections_{}", t.to_stored()[..7].replace('-', "_"));
        let in_month: String = cluster.psql(&url, &format!("SELECT COUNT(*) FROM {}", month(old)));
        assert_eq!(in_month, "1", "the old inspection is in its month's partition, not the default");
        assert_eq!(cluster.psql(&url, "SELECT COUNT(*) FROM inspections_default"), "0");
        let dropped = store.drop_expired(90 * day).await.unwrap();
        let left = store.after(0, 10).await.unwrap();
        let left: Vec<&str> = left.iter().map(|r| r.record.key.request_id.as_str()).collect();
        assert!(store.by_key(&record("old", old).key).await.unwrap().is_none());
        if same_month {
            assert_eq!((dropped, left), (1, vec!["new", "straddling"]));
            let kept = store.by_key(&record("straddling", straddling).key).await.unwrap();
            assert!(kept.is_some(), "a row that stays keeps its request key (a retry finds it)");
        } else {
            assert_eq!(dropped, 2);
        }
        assert!(cluster.psql(&url, &format!("SELECT to_regclass('{}') IS NULL", month(old))) == "t");
        // The same key may come again once its inspection is gone.
        store.insert(&record("old", now), &|id| Ok(id.to_string())).await.unwrap();

        // Images: a day 40 days back, and today's.
        cluster.psql(
            &url,
            "SELECT holesight_make_partitions(current_date, current_date, current_date - 40, current_date - 40); \
             INSERT INTO images (sha256, day, bytes) VALUES ('old', current_date - 40, '\\x00')",
        );
        let sha = holesight::store::sha256_hex(&[b"today"]);
        store.put_image(&sha, b"today").await.unwrap();
        store.put_image(&sha, b"today").await.unwrap();
        assert_eq!(store.prune_images(30 * day).await.unwrap(), 1, "the old day, whole");
        assert_eq!(store.image(&sha).await.unwrap().as_deref(), Some(&b"today"[..]), "stored once, kept");
        assert_eq!(store.image("old").await.unwrap(), None);
    });
}
