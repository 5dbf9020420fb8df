// The frame checks both streams share (viewer/src/frameCheck.js).
import assert from 'node:assert/strict';
import { test } from 'node:test';
import { frameVerdict, parseMessage } from '../src/frameCheck.js';

const rig = { targets: [ 'happy', 'mouthOpen' ] };
const frame = ( seq, weights = [ 0, 0.5 ], t = seq / 30 ) => ( { seq, t, weights } );

test( 'a frame is malformed before it is of another rig, and of another rig before stale', () => {

	assert.equal( frameVerdict( frame( 3 ), rig, 2 ), null );
	assert.equal( frameVerdict( frame( 2.5 ), rig, 2 ), 'malformed' );
	assert.equal( frameVerdict( frame( 3, [ 0, 1 ], '0.1' ), null, 2 ), 'malformed' );
	assert.equal( frameVerdict( { seq: 3, t: 0.1, weights: 'x' }, rig, 2 ), 'malformed' );
	assert.equal( frameVerdict( frame( 3 ), null, - 1 ), 'otherRig' );
	assert.equal( frameVerdict( frame( 3, [ 1 ] ), rig, 5 ), 'otherRig' );
	assert.equal( frameVerdict( frame( 3 ), rig, 2, false ), 'otherRig' );
	assert.equal( frameVerdict( frame( 2 ), rig, 2 ), 'stale' );

} );

test( 'only a JSON object is a message', () => {

	assert.deepEqual( parseMessage( '{"type":"frame"}' ), { type: 'frame' } );
	for ( const text of [ 'null', '3', '"s"', '{', '' ] ) assert.equal( parseMessage( text ), null );
	assert.deepEqual( parseMessage( '[1]' ), [ 1 ] ); // an array is an object: its type field is missing

} );
