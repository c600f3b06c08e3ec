-- woundview store, schema version 1 (the first schema), with a few rows: the fixture migrations start from.
-- Frozen: never regenerate it from the current code.
PRAGMA user_version = 1;
BEGIN TRANSACTION;
CREATE TABLE audit_log (
	id INTEGER NOT NULL PRIMARY KEY AUTOINCREMENT, 
	at DATETIME NOT NULL, 
	actor VARCHAR(80) NOT NULL, 
	role VARCHAR(20) NOT NULL, 
	action VARCHAR(60) NOT NULL, 
	patient_id INTEGER, 
	wound_id INTEGER, 
	origin VARCHAR(200) NOT NULL, 
	detail JSON NOT NULL
);
INSERT INTO "audit_log" VALUES(1,'2024-01-01 09:00:00.000000','nurse1','operator','create_patient',1,NULL,'local','{}');
INSERT INTO "audit_log" VALUES(2,'2024-01-01 10:05:00.000000','nurse1','operator','save_measurement',1,1,'local','{"visit_id": 1}');
CREATE TABLE capture_files (
	id INTEGER NOT NULL PRIMARY KEY AUTOINCREMENT, 
	capture_id INTEGER NOT NULL, 
	role VARCHAR(80) NOT NULL, 
	relpath VARCHAR(400) NOT NULL, 
	sha256 VARCHAR(64) NOT NULL, 
	size_bytes BIGINT NOT NULL, 
	FOREIGN KEY(capture_id) REFERENCES captures (id), 
	UNIQUE (relpath)
);
CREATE TABLE captures (
	id INTEGER NOT NULL PRIMARY KEY AUTOINCREMENT, 
	visit_id INTEGER NOT NULL, 
	folder VARCHAR(300) NOT NULL, 
	manifest_sha256 VARCHAR(64) NOT NULL, 
	device JSON, 
	source JSON, 
	created_at DATETIME NOT NULL, 
	FOREIGN KEY(visit_id) REFERENCES visits (id)
);
CREATE TABLE measurements (
	id INTEGER NOT NULL PRIMARY KEY AUTOINCREMENT, 
	visit_id INTEGER NOT NULL, 
	capture_id INTEGER, 
	version INTEGER NOT NULL, 
	supersedes_id INTEGER, 
	created_at DATETIME NOT NULL, 
	created_by VARCHAR(80) NOT NULL, 
	reason TEXT, 
	quality_status VARCHAR(20) NOT NULL, 
	quality_reasons JSON NOT NULL, 
	perimeter_mm FLOAT, 
	area_mm2 FLOAT, 
	box_length_mm FLOAT, 
	box_width_mm FLOAT, 
	box_depth_mm FLOAT, 
	length_mm FLOAT, 
	width_mm FLOAT, 
	max_depth_mm FLOAT, 
	mean_depth_mm FLOAT, 
	volume_mm3 FLOAT, 
	uncertainty JSON NOT NULL, 
	area_sdc_mm2 FLOAT, 
	algorithm_version VARCHAR(80), 
	model_version VARCHAR(200), 
	parameters JSON NOT NULL, 
	capture_sha256 VARCHAR(64), 
	document JSON NOT NULL, 
	CONSTRAINT uq_measurements_visit_version UNIQUE (visit_id, version), 
	FOREIGN KEY(visit_id) REFERENCES visits (id), 
	FOREIGN KEY(capture_id) REFERENCES captures (id), 
	FOREIGN KEY(supersedes_id) REFERENCES measurements (id)
);
INSERT INTO "measurements" VALUES(1,1,NULL,1,NULL,'2024-01-01 10:05:00.000000','nurse1','measured','ok','[]',62.8,342.4,20.0,20.0,3.0,20.0,20.0,3.0,1.5,485.4,'{"area_mm2": 6.8}',19.0,'0.0.9',NULL,'{}',NULL,'{"schema": "woundview/measurements/1", "perimeter_mm": 62.8, "area_mm2": 342.4, "box_length_mm": 20.0, "box_width_mm": 20.0, "box_depth_mm": 3.0, "length_mm": 20.0, "width_mm": 20.0, "max_depth_mm": 3.0, "mean_depth_mm": 1.5, "volume_mm3": 485.4, "uncertainty": {"area_mm2": 6.8}, "area_sdc_mm2": 19.0, "quality": {"status": "ok", "reasons": []}, "versions": {"woundview": "0.0.9"}}');
INSERT INTO "measurements" VALUES(2,2,NULL,1,NULL,'2024-01-29 10:05:00.000000','nurse1','measured','ok','[]',43.0,150.0,20.0,20.0,3.0,14.0,14.0,2.0,1.0,200.0,'{"area_mm2": 3.0}',8.3,'0.0.9',NULL,'{}',NULL,'{"schema": "woundview/measurements/1", "perimeter_mm": 43.0, "area_mm2": 150.0, "box_length_mm": 20.0, "box_width_mm": 20.0, "box_depth_mm": 3.0, "length_mm": 14.0, "width_mm": 14.0, "max_depth_mm": 2.0, "mean_depth_mm": 1.0, "volume_mm3": 200.0, "uncertainty": {"area_mm2": 3.0}, "area_sdc_mm2": 8.3, "quality": {"status": "ok", "reasons": []}, "versions": {"woundview": "0.0.9"}}');
CREATE TABLE operators (
	id INTEGER NOT NULL PRIMARY KEY AUTOINCREMENT, 
	username VARCHAR(80) NOT NULL, 
	display_name VARCHAR(200), 
	role VARCHAR(20) NOT NULL, 
	secret_hash VARCHAR(300) NOT NULL, 
	created_at DATETIME NOT NULL, 
	disabled BOOLEAN NOT NULL, 
	UNIQUE (username)
);
INSERT INTO "operators" VALUES(1,'nurse1','Nurse One','operator','scrypt$15$8$1$AAAAAAAAAAAAAAAAAAAAAA==$AAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAA=','2024-01-01 09:00:00.000000',0);
CREATE TABLE patients (
	id INTEGER NOT NULL PRIMARY KEY AUTOINCREMENT, 
	pseudonym VARCHAR(40) NOT NULL, 
	name VARCHAR(200), 
	external_ref VARCHAR(100), 
	birth_date VARCHAR(10), 
	created_at DATETIME NOT NULL, 
	UNIQUE (pseudonym)
);
INSERT INTO "patients" VALUES(1,'P-FIXTURE1',NULL,NULL,'1950','2024-01-01 09:00:00.000000');
CREATE TABLE visits (
	id INTEGER NOT NULL PRIMARY KEY AUTOINCREMENT, 
	wound_id INTEGER NOT NULL, 
	visited_at DATETIME NOT NULL, 
	operator_id INTEGER, 
	note TEXT, 
	FOREIGN KEY(wound_id) REFERENCES wounds (id), 
	FOREIGN KEY(operator_id) REFERENCES operators (id)
);
INSERT INTO "visits" VALUES(1,1,'2024-01-01 10:00:00.000000',1,NULL);
INSERT INTO "visits" VALUES(2,1,'2024-01-29 10:00:00.000000',1,NULL);
CREATE TABLE wounds (
	id INTEGER NOT NULL PRIMARY KEY AUTOINCREMENT, 
	patient_id INTEGER NOT NULL, 
	label VARCHAR(40) NOT NULL, 
	body_site VARCHAR(200) NOT NULL, 
	body_site_code VARCHAR(40), 
	clock_reference VARCHAR(10) NOT NULL, 
	created_at DATETIME NOT NULL, 
	FOREIGN KEY(patient_id) REFERENCES patients (id)
);
INSERT INTO "wounds" VALUES(1,1,'W1','left heel',NULL,'heel','2024-01-01 09:00:00.000000');
CREATE INDEX ix_wounds_patient_id ON wounds (patient_id);
CREATE INDEX ix_captures_visit_id ON captures (visit_id);
CREATE INDEX ix_captures_manifest_sha256 ON captures (manifest_sha256);
CREATE INDEX ix_capture_files_capture_id ON capture_files (capture_id);
CREATE TRIGGER audit_log_no_update BEFORE UPDATE ON audit_log BEGIN SELECT RAISE(ABORT, 'audit_log is append-only'); END;
CREATE TRIGGER audit_log_no_delete BEFORE DELETE ON audit_log BEGIN SELECT RAISE(ABORT, 'audit_log is append-only'); END;
DELETE FROM "sqlite_sequence";
INSERT INTO "sqlite_sequence" VALUES('patients',1);
INSERT INTO "sqlite_sequence" VALUES('wounds',1);
INSERT INTO "sqlite_sequence" VALUES('operators',1);
INSERT INTO "sqlite_sequence" VALUES('visits',2);
INSERT INTO "sqlite_sequence" VALUES('measurements',2);
INSERT INTO "sqlite_sequence" VALUES('audit_log',2);
COMMIT;
